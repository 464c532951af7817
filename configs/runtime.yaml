# lm-run settings. Every key can be overridden with --set section.key=value
# (e.g. --set loop.rate_hz=10) or by a YAML file given with --config.

inference:
  # Execution providers in order of preference; missing ones are skipped with a warning.
  # OpenVINOExecutionProvider is in the onnxruntime-openvino build (Intel CPUs; docs/int8.md, "OpenVINO").
  providers: [TensorrtExecutionProvider, CUDAExecutionProvider, OpenVINOExecutionProvider, CPUExecutionProvider]
  # onnxruntime intra-op threads per session (0 = one per core).
  threads: 0
  # Graph optimisation: disable, basic, extended, all.
  optimization: all
  # Spinning idle worker threads steal the cores from the other session: keep off on a shared CPU.
  spinning: false
  # Flush denormal floats to zero in the CPU kernels (a trained network's dead channels make values
  # below 1e-38 that x86 computes on far more slowly; no output changes beyond 1e-38).
  denormals_as_zero: true
  # Warm-up inferences at start.
  warmup_runs: 3
  # TensorRT engine cache directory (empty = none).
  trt_cache_dir: ""
  # The device the OpenVINO provider runs on: CPU, GPU or NPU.
  openvino_device: CPU
  # Use the bundle's step.onnx + goal.onnx where it has them (one session run a step, the goal's
  # share of the head once an episode); false: encoder.onnx + head.onnx.
  step_graph: true
  # int8 bundles: onnxruntime's kernel for the convolutions, gemm (its QGEMM, on AMX tiles where the
  # CPU has them), indirect (its symmetric indirect convolution) or auto (gemm where the CPU has
  # AMX-INT8). The outputs are the same; on a 2-core AMX Xeon gemm makes the step 15% faster.
  int8_conv: auto
  # ... for convolutions with at least this many weights per output channel (C_in * kh * kw).
  int8_gemm_min_depth: 1024
  # int8 bundles: a convolution whose input has a nonzero zero point (a ResNet's first, on the
  # image) runs with uint8 weights (the same numbers) on onnxruntime's exact uint8 x uint8 kernel,
  # because on CPUs without VNNI or AMX the uint8 x int8 kernel's int16 sums saturate on such
  # inputs (all-three agreement of a trained ResNet18-uni's int8 alone: 92% -> 95%, same speed).
  # auto (where the CPU lacks VNNI and AMX), on or off.
  int8_saturation_guard: auto
  # Threads that resize the camera images to the bundle's size (0 = one per core, at most one per view).
  preprocess_threads: 0
  # int8 bundles with an fp32 fallback (lm-export's quantization.fallback_margin): step the fp32
  # encoder instead where the int8 decision is a near tie, as the export's agreement check did.
  # false: int8 alone (faster on those steps; 0.7 to 5 points less agreement with fp32 on MAP 2 at
  # 224, docs/int8.md).
  int8_fallback: true

action:
  # velocity (hold for ttl_s, re-sent every period) or displacement (one relative move per decision).
  mode: velocity
  # Speed per axis for a +-1 decision: m/s, m/s, rad/s.
  vx: 0.2
  vy: 0.2
  wz: 0.3
  # Limits of the commanded vector: above them the whole vector is scaled down.
  max_linear_speed: 0.25
  max_angular_speed: 0.35
  # displacement mode: one relative move (m, m, rad), as the thesis authors' robot code does.
  step_x: 0.2
  step_y: 0.2
  step_yaw: 0.2
  # displacement mode: time one move may take (s); run the loop at <= 1 / step_time_s Hz.
  step_time_s: 1.0
  # Lifetime of every motion command (s): a dead runtime stops the robot within it.
  ttl_s: 0.6

loop:
  # Control rate (Hz).
  rate_hz: 5.0
  # Latency budget of one step in ms (0 = one period).
  budget_ms: 0
  # Steps to run (0 = until the episode ends).
  max_steps: 0
  # Before the robot moves, time this many steps on its first frames, one a period as the loop
  # steps them; refuse to start when the median step misses the budget, and say what rate the
  # bundle can hold here (0 = no check).
  startup_check_steps: 3
  # ... refusing when that median takes more than this share of the budget: the rest is for the
  # slower steps (a step over the budget stops the robot; three in a row end the run).
  startup_headroom: 0.8
  # Step records an episode keeps in memory, the newest (for its report and latency figures):
  # a run of any length stays bounded. 20,000 is 66 min at 5 Hz.
  keep_steps: 20000

safety:
  # A frame older than this (s), or a missing camera, stops the robot.
  max_frame_age_s: 0.5
  # Consecutive steps over budget that abort the episode.
  max_consecutive_misses: 3
  # Top-class probability below this stops the robot (0 = off).
  min_confidence: 0.0
  # Consecutive [1, 1, 1] decisions that end the episode as reached.
  stop_after: 2
  # Episode time limit (s).
  max_episode_s: 100.0
  # Grounded encoders: consecutive steps without the target that end the episode (target_lost).
  max_lost_steps: 3
  # A frame stamped further than this ahead of the runtime's clock (s) is invalid (a clock or
  # time-sync fault: its age would look fresh).
  max_frame_ahead_s: 0.25

zenoh:
  # Key prefix of the robot's topics.
  robot: lastmeter/mock
  # Endpoints to listen on / connect to. Loopback only by default; to reach a robot on
  # another machine change only these.
  listen: []
  connect: [tcp/127.0.0.1:7448]
  mode: peer
  # Transport lease (ms): a frozen peer is declared dead after about this long.
  link_lease_ms: 2000
  # Frames on the wire: raw or jpeg.
  encoding: raw
  jpeg_quality: 80
  # Lifetime (s) of the zero-velocity command a stop sends.
  stop_ttl_s: 1.0
  # Security for a link over a network (docs/zenoh-security.md); off on loopback.
  # TLS (tls/HOST:PORT endpoints): the CA that signed the peers' certificates, and this side's
  # certificate and key (the listening side always; the connecting side too with tls_mutual).
  tls_root_ca: ""
  tls_certificate: ""
  tls_private_key: ""
  tls_mutual: false
  # User/password authentication: the user this side connects as (its password from the
  # environment variable password_env, never a file); the listening side accepts users_file's
  # "user:password" lines.
  user: ""
  password_env: LASTMETER_ZENOH_PASSWORD
  users_file: ""
  # On the listening (robot) side: only runtime_user may command, subscribe and query.
  access_control: false
  runtime_user: runtime
  # Seconds to wait for a simulated robot's goal views.
  goal_timeout_s: 10.0

mock:
  # Frames per second per camera.
  rate_hz: 15.0
  # Size (height, width) of the mock's camera images.
  image_size: [224, 224]
  # Seconds to wait for lm-mock-robot to come up.
  start_timeout_s: 30.0
  # The world lm-run --mock drives in (map1 ... map5, or a world YAML file): MAP 5, a new chair
  # in a new room.
  world: map5
  # Where the first episode starts, as the thesis gives its starts around the goal pose
  # (lm-run --start R,A,O): the chair behind the robot, to its side.
  start:
    # R: metres from the goal position.
    radius_m: 1.0
    # A: approach angle from the target's front (0: straight out from the seat, +-90: beside it).
    approach_deg: 25.0
    # O: heading from the goal heading (0: facing the target as at the goal, 180: away from it).
    heading_deg: -135.0
  # A start pose in the world's own frame (x m, y m, yaw rad) instead of start; null: start.
  start_pose: null
  # Steps of `lm-run --mock` when neither --steps nor loop.max_steps is set (30 s at 5 Hz).
  default_steps: 150
  # The mock renders its cameras on the runtime's own cores, so its steps' tail is longer than on
  # a robot. Where the start-up check's median step takes more than this share of the period
  # (the budget being one period, the rate not given), run the mock at the rate where it takes
  # that share instead, and say so (0: never; refuse as lm-run --robot spot does).
  adapt_headroom: 0.6

spot:
  # Robot hostname or IP (or --hostname).
  hostname: ""
  # Secure-channel port for a robot behind a forwarded port (0 = default 443), and its CA file.
  port: 0
  cert: ""
  # Our own e-stop endpoint's timeout (s): a dead or hung runtime cuts motor power after it.
  estop_timeout_s: 2.0
  # false only when another e-stop endpoint is known to hold the robot (--no-estop).
  use_estop: true
  # Take the lease by force (--take-lease) instead of acquiring it.
  take_lease: false
  # Power on and stand at start; sit and power off gently at the end.
  power_on_and_stand: true
  sit_and_power_off: true
  time_sync_timeout_s: 5.0
  power_timeout_s: 20.0
  # Seconds to wait for authentication, and for the robot to stand up or sit down.
  auth_timeout_s: 5.0
  stand_timeout_s: 10.0
  # Stitched front view: size [height, width], horizontal field of view (deg), plane distance (m).
  front_size: [240, 480]
  front_fov_deg: 120.0
  front_plane_m: 2.0
  # The body frame's origin above the floor with the robot standing (m): where the geometry
  # features' camera heights start.
  body_height_m: 0.52
  # A geometry bundle whose cameras differ from the robot's own calibration (intrinsics and frame
  # tree): robot = compute the features with the robot's (and say so); refuse = end the start-up in
  # one line naming the camera and the difference.
  calibration: robot
  # Timeout of one RPC (s).
  rpc_timeout_s: 1.0
  # How often the background thread asks for the five body-camera images (Hz; they run at ~15).
  image_poll_hz: 15.0
  # The control loop must have asked for frames within this long (s) for the lease keep-alive to go on.
  heartbeat_timeout_s: 2.0

grounding:
  # Grounded SAM2 bundles. A box is kept when its best prompt-token score exceeds box_threshold
  # and some word of the prompt scores above text_threshold (the thesis: 0.4 and 0.45).
  box_threshold: 0.4
  text_threshold: 0.45
  # OWLv2 bundles score each image patch's box against the prompt; keep those above this.
  owlv2_threshold: 0.1
  # Where the target's masks come from: auto (the bundle's own stage), detector (a Grounded SAM2
  # bundle's detector, then SAM2), segmenter (a geometry bundle's category segmenter, lm-export
  # --segmenter), or oracle: the mock's segmentation (lm-mock-robot --target-masks), for
  # evaluating the head alone.
  source: auto
  # Boxes in one view overlapping by more than this IoU are merged into the largest.
  merge_iou: 0.7
  # The authors' goal check, off by default: also stop when IoU(goal box, box) > goal_iou and
  # the masks' centres differ by less than goal_centre_dx_px in x in the front view.
  goal_check: false
  goal_iou: 0.6
  goal_centre_dx_px: 25.0
  # Segmenter: a pixel is the target's where the prompt's category has at least this probability;
  # a view's mask of fewer pixels than segmenter_min_pixels counts as not found.
  segmenter_threshold: 0.5
  segmenter_min_pixels: 20
  # When no view shows the target, the segmenter looks again at each view's horizon band magnified
  # this many times, in 2 x zoom - 1 tiles (a chair 2 m off is a few pixels at its input size); 0 = never.
  segmenter_zoom: 2

# Geometry bundles follow the target's masks over steps (runtime/target_track.py); lm-train
# --recipe trains with the same settings, so change them before training, not only on the robot.
tracking:
  enabled: true
  # With no target followed yet (first step, goal views), a mask component further than gate_deg
  # from the largest one and smaller than this share of its area is dropped as a false positive.
  min_component_share: 0.2
  # A component is the target's when its body-bearing span comes within this of the last step's (deg).
  gate_deg: 20.0
  # Steps a view's vanished mask is held at its last one (0 = never); held steps count as seen, so
  # target_lost ends the episode after hold_steps + safety.max_lost_steps steps without the target.
  hold_steps: 2
  # A mask within this share of the image width of a side edge is leaving the view: not held.
  edge_share: 0.04
  # Follow the goal's object among others of its category (several chairs): the components are
  # grouped into objects, the goal's is the one its front view faces (or the prompt's colour), and
  # each step's the one that looks like it, where it was. false: every chair near the largest counts.
  identity: true
  # Components whose bearing spans come within this are one object (deg).
  merge_deg: 3.0
  # An object whose appearance distance from the goal's target exceeds this is another object
  # (0: the same histogram of hues and lightness, 1: nothing in common).
  appearance_accept: 0.45
  # Two objects within this appearance distance of each other, with no place to tell them apart:
  # the robot holds (target_ambiguous) rather than guess.
  appearance_margin: 0.15
  # Objects smaller than this share of a view's pixels are not candidates (the segmenter's specks).
  min_object_share: 0.001
  # An object that does not look like the target is cut to the pixels of the target's own colours
  # (bins holding at least this share of its histogram) and looked at again: the target where its
  # mask runs into another chair's beside or behind it (0: never cut).
  split_mass: 0.04

# Before the head's stop goes through (geometry bundles), turn and step until the views agree
# with the goal views: the target centred and at its range, the room around it where it was.
alignment:
  enabled: true
  # The alignment takes over a stop only where the target is within engage_centre_deg of its goal
  # bearing and its lowest row within engage_range (share of the image height) of the goal's.
  engage_centre_deg: 10.0
  engage_range: 0.1
  # Agreement: the views' panorama of edges within this of the goal's (deg) ...
  heading_tolerance_deg: 3.5
  # ... the target's bearing in the front view within this of the goal's (deg) ...
  centre_tolerance_deg: 3.5
  # ... and its lowest row within this share of the image height of the goal's.
  range_tolerance: 0.03
  # The panorama must match the goal's by at least this correlation, else the room is not the
  # goal's and the head's stop goes through.
  min_score: 0.4
  # Largest heading error searched (deg).
  max_shift_deg: 30.0
  # Steps of alignment before the stop is given back to the head.
  max_steps: 60

# Seconds to wait for the robot's link at start.
connect_timeout_s: 10.0
