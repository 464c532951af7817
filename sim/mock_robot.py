"""``lm-mock-robot``: a separate process that behaves like a robot on the Zenoh link.

It publishes the four views at a fixed rate, rendered by MuJoCo from its planar pose, applies
the velocity commands it receives until their TTL runs out, publishes its pose, answers goal-view
queries, and injects faults on request (``<robot>/sim/fault``, or ``--fault`` at start):

- ``stop_publishing``: no more frames from any camera;
- ``delay:SECONDS``: frames arrive SECONDS after their capture stamp;
- ``drop_camera:VIEW``: one camera goes silent;
- ``corrupt:VIEW``: that camera's frames are truncated;
- ``die``: the process exits at once, without closing anything;
- ``clear``: back to normal;
- ``reset:X,Y,YAW``: put the robot at a pose, stopped (how ``lm-eval`` starts each episode);
- ``episode:K``: put the robot at episode K's start, stopped (how ``lm-run --mock`` starts its
  episodes after the first: ``sim/mock_episodes.py``).

``<robot>/sim/info`` answers with the world, the goal and target poses, the current pose, the
centre of mass of the target's mask (MuJoCo segmentation) in the current and the goal front
views, which ``lm-eval`` scores, and the running episode's start and error from the goal pose,
which ``lm-run --mock`` reports.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from configs.errors import UserError, add_debug_flag, run_reporting_errors
from configs.loader import check_output_file, parse_image_size, parse_triple
from drivers.base import VIEWS, target_stream
from drivers.mock import MAX_EPISODE, StartSpec, start_overrides
from drivers.zenoh_link import CommandMessage, Keys, ZenohConfig, encode_frame, open_session
from runtime.rate import RateKeeper
from sim.kinematics import PlanarBody, Pose
from sim.mask_noise import MaskNoiseConfig, noisy_mask
from sim.fault_schedule import parse_fault
from sim.mock_episodes import EpisodeLog, start_list
from sim.settings import load_sim_config

log = logging.getLogger("lm-mock-robot")

@dataclass
class Faults:
    stop_publishing: bool = False
    delay_s: float = 0.0
    dropped: set[str] = field(default_factory=set)
    corrupt: set[str] = field(default_factory=set)

    def apply(self, spec: str) -> bool:
        """Apply ``kind[:arg]``; returns False for ``die`` (the caller exits)."""
        kind, _, arg = spec.partition(":")
        if kind == "reset":
            return True  # handled by the robot: it moves the body
        if kind == "clear":
            self.__init__()  # type: ignore[misc]
        elif kind == "stop_publishing":
            self.stop_publishing = True
        elif kind == "delay":
            delay = float(arg or 1.0)
            if not 0 <= delay <= MAX_FAULT_DELAY_S:
                raise ValueError(f"fault {spec!r}: the delay must be in [0, {MAX_FAULT_DELAY_S:g}] s")
            self.delay_s = delay
        elif kind in ("drop_camera", "corrupt"):
            view = arg or "front"
            if view not in STREAMS:
                raise ValueError(f"fault {spec!r}: no camera {view!r} (one of {', '.join(STREAMS)})")
            (self.dropped if kind == "drop_camera" else self.corrupt).add(view)
        elif kind == "die":
            return False
        else:
            raise ValueError(f"unknown fault {spec!r}")
        return True


#: The longest delay a fault may put on the frames, and the longest fault message read.
MAX_FAULT_DELAY_S = 60.0
MAX_FAULT_BYTES = 256
#: Every stream a fault may name: the views and their oracle masks.
STREAMS = VIEWS + tuple(target_stream(v) for v in VIEWS)


class Inbox:
    """What the mock robot does with each message it reads, apart from the link that brings it.

    A well-formed, fresh command within the ceilings moves the body (``PlanarBody.command``);
    anything else (any bytes at all) is dropped with one warning and counted, and nothing here
    raises: one message cannot bring the robot down or set it moving. Faults are the tests'
    hook (``die`` ends the process on purpose); a malformed one is logged and ignored.
    """

    def __init__(self, body: PlanarBody, faults: Faults, episodes: EpisodeLog | None = None) -> None:
        self.body = body
        self.faults = faults
        self.episodes = episodes
        self.dropped = 0

    def command(self, payload: bytes, now_s: float) -> bool:
        """True when the command was accepted."""
        try:
            message = CommandMessage.decode(payload)
            return self.body.command(message.to_command(), message.stamp_s, now_s, message.seq)
        except ValueError as exc:
            self.dropped += 1
            log.warning("bad command ignored: %s", str(exc)[:200])
            return False

    def fault(self, payload: bytes | str) -> bool:
        """Apply a fault message; False for ``die`` (the caller exits)."""
        raw = payload.encode("utf-8", errors="replace") if isinstance(payload, str) else bytes(payload)
        if len(raw) > MAX_FAULT_BYTES:
            log.error("fault message of %d bytes ignored (at most %d)", len(raw), MAX_FAULT_BYTES)
            return True
        spec = raw.decode("utf-8", errors="replace").strip()
        if spec.startswith("reset:"):
            try:
                x, y, yaw = parse_pose(spec.partition(":")[2])
            except UserError as exc:
                log.error("%s", exc)
                return True
            self._place((x, y, yaw))
            return True
        if spec.startswith("episode:") and self.episodes is not None:
            try:
                index = int(spec.partition(":")[2])
                if not 0 <= index <= MAX_EPISODE:
                    raise ValueError
            except ValueError:
                log.error("episode %r is not a whole number in [0, %d]", spec.partition(":")[2][:40], MAX_EPISODE)
                return True
            self._place(self.episodes.begin(index))
            return True
        log.warning("fault injected: %r", spec[:80])
        try:
            return self.faults.apply(spec)
        except ValueError as exc:
            log.error("%s", exc)
            return True

    def _place(self, pose: tuple[float, float, float]) -> None:
        self.body.stop()
        self.body.pose.x, self.body.pose.y, self.body.pose.yaw = pose


def parse_pose(text: str) -> tuple[float, float, float]:
    return parse_triple(text, "pose", "x,y,yaw (metres, metres, radians)")


class SimulatedRobot:
    """The mock robot's main loop: commands -> kinematics -> render -> publish."""

    def __init__(self, zenoh_config: ZenohConfig, listen: tuple[str, ...], rate_hz: float,
                 image_size: tuple[int, int], start_pose: tuple[float, float, float] | None, world: str = "map1",
                 scheduled_faults: list[tuple[float, str]] | None = None, target_masks: bool = False,
                 mask_noise: MaskNoiseConfig | None = None, start: tuple[float, float, float] = StartSpec().values,
                 one_start: bool = False, plot: str | None = None) -> None:
        """``start_pose`` (the world's frame) or else ``start`` (R m, A deg, O deg around the goal
        pose) is where the first episode starts; later ones (``episode:K``) start there too with
        ``one_start`` or a given pose, else at the world's other hard test starts. ``plot``: a PNG
        of every episode's path, written when the mock stops."""
        from sim.scene import SceneRenderer
        from sim.world import load_world

        self.config = zenoh_config
        self.listen = listen
        self.keys = Keys(zenoh_config.robot)
        self.rate_hz = rate_hz
        self.world = load_world(world)
        placed = {self.world.target_body: self.world.target_pose} if self.world.target_pose else None
        self.renderer = SceneRenderer(self.world.scene, image_size, VIEWS, body_poses=placed,
                                      target_body=self.world.target_body, others=self.world.others)
        if self.world.seed is not None:  # a randomised world: its room, chairs and clutter
            from sim.procedural import RandomWorld

            RandomWorld.sample(self.world.seed).apply(self.renderer)
        self.target_pose = self.renderer.body_pose(self.world.target_body)
        self.goal_pose = self.world.goal_pose(self.target_pose)
        self.episodes = EpisodeLog(start_list(self.world, self.goal_pose, start, start_pose,
                                              repeat=one_start), self.goal_pose,
                                   self.world.name, self.world.prompt)
        self.body = PlanarBody(Pose(*self.episodes.start.pose))
        self.plot = plot
        self.faults = Faults()
        self.inbox = Inbox(self.body, self.faults, self.episodes)
        self.scheduled = sorted(scheduled_faults or [])
        # The simulator's oracle: each view's target mask as one more camera stream, "<view>_target".
        self.target_masks = target_masks
        # With ``mask_noise.enabled``, those masks are imperfect on purpose (sim/mask_noise.py).
        self.mask_noise = mask_noise if mask_noise is not None and mask_noise.enabled else None
        self._noise_rng = np.random.default_rng(mask_noise.seed if mask_noise is not None else 0)
        self.running = True
        self.seq = 0

    def run(self) -> None:
        import zenoh

        session = open_session(self.config, listen=self.listen)
        declared = []
        try:
            publishers = {
                view: session.declare_publisher(self.keys.image(view), congestion_control=zenoh.CongestionControl.DROP)
                for view in VIEWS + (tuple(target_stream(v) for v in VIEWS) if self.target_masks else ())
            }
            pose_pub = session.declare_publisher(self.keys.pose)
            commands = session.declare_subscriber(self.keys.cmd_vel, zenoh.handlers.FifoChannel(256))
            faults = session.declare_subscriber(self.keys.fault, zenoh.handlers.FifoChannel(16))
            goal = session.declare_queryable(f"{self.keys.goal}/*", zenoh.handlers.FifoChannel(4))
            info = session.declare_queryable(self.keys.sim_info, zenoh.handlers.FifoChannel(4))
            token = session.liveliness().declare_token(self.keys.alive("robot"))
            declared = [*publishers.values(), pose_pub, commands, faults, goal, info, token]
            log.info("mock robot up: %s, %d Hz, listening on %s", self.keys.robot, self.rate_hz, ", ".join(self.listen))
            rate = RateKeeper(self.rate_hz)
            started = time.time()
            while self.running:
                now = time.time()
                while self.scheduled and now - started >= self.scheduled[0][0]:
                    if not self.inbox.fault(self.scheduled.pop(0)[1]):
                        os._exit(3)
                while (sample := faults.try_recv()) is not None:
                    if not self.inbox.fault(sample.payload.to_bytes()):
                        os._exit(3)  # die: no cleanup, like a crashed robot process
                while (sample := commands.try_recv()) is not None:
                    self.inbox.command(sample.payload.to_bytes(), time.time())
                self.body.advance(time.time())
                self.episodes.record(self._pose())
                while (query := goal.try_recv()) is not None:
                    self._answer_goal(query)
                while (query := info.try_recv()) is not None:
                    self._answer_info(query)
                self._publish_frames(publishers)
                pose_pub.put(json.dumps(self._state()).encode())
                rate.keep_time()
        finally:
            for entity in declared:
                try:
                    entity.undeclare()
                except Exception:  # noqa: BLE001
                    pass
            session.close()
            self._write_plot()
            self.renderer.close()

    def _pose(self) -> tuple[float, float, float]:
        return self.body.pose.x, self.body.pose.y, self.body.pose.yaw

    def _write_plot(self) -> None:
        if not self.plot:
            return
        try:
            written = self.episodes.plot(self.plot, self.world.name, self.renderer.footprints(), self.target_pose,
                                         self._pose())
        except Exception as exc:  # noqa: BLE001 - a plot that fails must not hide how the run ended
            log.error("could not write the plot %s: %s", self.plot, str(exc)[:200])
            return
        log.info("plotted %s" if written else "no plot %s: matplotlib is missing (pip install 'lastmeter[sim]')",
                 self.plot)

    def _state(self) -> dict:
        pose = self.body.pose
        return {
            "x": pose.x, "y": pose.y, "yaw": pose.yaw, "stamp": time.time(),
            "velocity": list(self.body.velocity), "moving": self.body.moving,
            "end_time": self.body.end_time_s, "last_seq": self.body.last_seq,
            "rejected": self.body.rejected, "expiries": self.body.expiries,
        }

    def _publish_frames(self, publishers) -> None:
        if self.faults.stop_publishing:
            return
        pose = self.body.pose
        stamp = time.time()
        images = self.rendered(pose.x, pose.y, pose.yaw)
        self.seq += 1
        for view, image in images.items():
            if view in self.faults.dropped:
                continue
            encoding = self.config.encoding if view in VIEWS else "raw"  # masks stay exact
            payload, attachment = encode_frame(image, self.seq, stamp - self.faults.delay_s,
                                               encoding, self.config.jpeg_quality)
            if view in self.faults.corrupt:
                payload = payload[: len(payload) // 2]
            publishers[view].put(payload, attachment=attachment)

    def _answer_info(self, query) -> None:
        from sim.metrics import mask_centre_of_mass

        pose = self.body.pose
        achieved = mask_centre_of_mass(self.renderer.target_mask("front", pose.x, pose.y, pose.yaw))
        goal = mask_centre_of_mass(self.renderer.target_mask("front", *self.goal_pose))
        info = {
            "world": self.world.name, "prompt": self.world.prompt, "goal_pose": list(self.goal_pose),
            "target_pose": list(self.target_pose), "pose": [pose.x, pose.y, pose.yaw],
            "front_com_px": achieved, "goal_front_com_px": goal, "front_width_px": self.renderer.image_size[1],
            "outcome": self.episodes.outcome(self._pose()),
        }
        query.reply(self.keys.sim_info, json.dumps(info).encode())
        query.drop()

    def rendered(self, x: float, y: float, yaw: float, goal: bool = False) -> dict:
        """The views at a pose, and with ``target_masks`` each view's target mask (uint8 0/255).

        With mask noise, the goal views' masks are never dropped: the runtime refuses goal views
        that do not show the target, so a deployed goal always shows it (the user records again).
        """
        images = self.renderer.render(x, y, yaw)
        noise = self.mask_noise
        if noise is not None and goal:
            noise = dataclasses.replace(noise, drop_view_p=0.0)
        if self.target_masks:
            for view in VIEWS:
                mask = self.renderer.target_mask(view, x, y, yaw)
                if noise is not None:
                    mask = noisy_mask(mask, noise, self._noise_rng)
                images[target_stream(view)] = mask.astype(np.uint8) * 255
        return images

    def _answer_goal(self, query) -> None:
        images = self.rendered(*self.goal_pose, goal=True)
        for view, image in images.items():
            payload, attachment = encode_frame(image, 0, time.time())
            query.reply(f"{self.keys.goal}/{view}", payload, attachment=attachment)
        query.drop()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lm-mock-robot", description=__doc__.splitlines()[0])
    parser.add_argument("--spot", action="store_true",
                        help="run a simulated Spot for lm-run --robot spot instead (lm-mock-robot --spot --help)")
    parser.add_argument("--robot", help="key prefix of the robot's topics (zenoh.robot)")
    parser.add_argument("--listen", action="append", default=[],
                        help="endpoint to listen on (default: zenoh.connect, where lm-run connects)")
    parser.add_argument("--rate", type=float, help="frames per second per camera (mock.rate_hz)")
    parser.add_argument("--image-size", help="HEIGHTxWIDTH of the camera images (mock.image_size)")
    parser.add_argument("--start-pose", help="x,y,yaw in m, m, rad in the world's frame (mock.start_pose)")
    parser.add_argument("--start", metavar="R,A,O", help="the first episode's test start around the goal pose: R m, "
                        "approach A deg, heading O deg (mock.start)")
    parser.add_argument("--one-start", action="store_true", help="every episode (episode:K) starts at the first start")
    parser.add_argument("--world", help="map1 ... map5, random:<seed>, or a world YAML file (sim/worlds/; default mock.world)")
    parser.add_argument("--plot", metavar="FILE.png", help="draw every episode's path over the room's plan when the mock stops")
    parser.add_argument("--encoding", choices=["raw", "jpeg"], help="frames on the wire (zenoh.encoding)")
    parser.add_argument("--target-masks", action="store_true",
                        help="also publish each view's target mask (the renderer's segmentation) as '<view>_target'")
    parser.add_argument("--mask-noise", action="store_true",
                        help="with --target-masks: imperfect masks (mask_noise: in configs/sim.yaml)")
    parser.add_argument("--fault", action="append", default=[], help="kind[:arg][@seconds], e.g. drop_camera:left@3")
    parser.add_argument("--config", metavar="FILE", help="YAML file layered over configs/runtime.yaml and sim.yaml (mock:, zenoh:, mask_noise:)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set mock.rate_hz=10")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--spot" in argv:  # a simulated Spot over gRPC instead: its own flags (sim/spot_robot.py)
        from sim.spot_robot import main as spot_main

        return spot_main([a for a in argv if a != "--spot"])
    logging.basicConfig(level=logging.INFO, format="lm-mock-robot: %(message)s")
    parser = build_parser()
    add_debug_flag(parser)
    args = parser.parse_args(argv)

    def start() -> int:
        flags = [f"mock.rate_hz={args.rate!r}"] if args.rate is not None else []  # the setting's own rule
        flags += ["mask_noise.enabled=true"] if args.mask_noise else []
        flags += start_overrides(args.start) if args.start else []
        if args.plot:
            check_output_file(args.plot, "--plot")
        settings = load_sim_config(args.config, [*args.overrides, *flags])
        mock, zenoh = settings.mock, settings.zenoh
        image_size = parse_image_size(args.image_size) if args.image_size else mock.image_size
        start_pose = parse_pose(args.start_pose) if args.start_pose else mock.start_pose
        listen = tuple(args.listen) or zenoh.connect
        try:
            config = dataclasses.replace(zenoh, robot=args.robot or zenoh.robot, listen=listen, connect=(),
                                         encoding=args.encoding or zenoh.encoding)
            faults = [parse_fault(f) for f in args.fault]
        except ValueError as exc:
            raise UserError(str(exc)) from None
        robot = SimulatedRobot(config, listen, mock.rate_hz, image_size, start_pose, args.world or mock.world, faults,
                               target_masks=args.target_masks, mask_noise=settings.mask_noise, start=mock.start.values,
                               one_start=args.one_start, plot=args.plot)

        def shutdown(signum, _frame):
            robot.running = False

        signal.signal(signal.SIGTERM, shutdown)
        signal.signal(signal.SIGINT, shutdown)
        robot.run()
        return 0

    return run_reporting_errors("lm-mock-robot", start, debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
