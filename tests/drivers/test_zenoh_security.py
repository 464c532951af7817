"""The Zenoh link with TLS, user/password authentication and the robot side's access control, on loopback.

Certificates are made by the test (openssl, a CA and one certificate per side for 127.0.0.1).
"""

import subprocess
import time

import pytest

from drivers.base import VIEWS, Command, CommandMode, PersistentDriverError
from drivers.mock import free_loopback_port
from drivers.zenoh_link import Keys, ZenohConfig, open_session
from drivers.zenoh_robot import ZenohRobot
from tests.drivers.test_zenoh_robot import wait_for


def openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """A CA, a second (untrusted) CA, and certificates for the robot and the runtime on 127.0.0.1."""
    root = tmp_path_factory.mktemp("pki")
    for ca in ("ca", "other-ca"):
        openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{ca}.key", "-out", f"{ca}.crt",
                "-days", "2", "-subj", f"/CN=lastmeter test {ca}", cwd=root)
    (root / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    for name in ("robot", "runtime"):
        openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
                "-subj", f"/CN={name}", cwd=root)
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
                "-out", f"{name}.crt", "-days", "2", "-extfile", "san.ext", cwd=root)
    (root / "users.txt").write_text("runtime:s3cret\nviewer:other\n")
    return root


class SecureRobot:
    """The robot's end over TLS: it listens, authenticates users, and applies its access control."""

    def __init__(self, pki, robot: str, mutual: bool = False) -> None:
        import zenoh

        self.endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
        self.keys = Keys(robot)
        self.config = ZenohConfig(robot=robot, listen=(self.endpoint,), connect=(), tls_root_ca=str(pki / "ca.crt"),
                                  tls_certificate=str(pki / "robot.crt"), tls_private_key=str(pki / "robot.key"),
                                  tls_mutual=mutual, users_file=str(pki / "users.txt"), access_control=True)
        self.session = open_session(self.config)
        self.token = self.session.liveliness().declare_token(self.keys.alive("robot"))
        self.commands = self.session.declare_subscriber(self.keys.cmd_vel, zenoh.handlers.FifoChannel(64))

    def received(self) -> list[bytes]:
        out = []
        while (sample := self.commands.try_recv()) is not None:
            out.append(sample.payload.to_bytes())
        return out

    def close(self) -> None:
        self.commands.undeclare()
        self.token.undeclare()
        self.session.close()


@pytest.fixture
def robot(pki, tmp_path):
    peer = SecureRobot(pki, f"test/{tmp_path.name}")
    yield peer
    peer.close()


def runtime_config(robot, pki, ca="ca.crt", **extra):
    return ZenohConfig(robot=robot.keys.robot, connect=(robot.endpoint,), tls_root_ca=str(pki / ca), user="runtime", **extra)


def test_the_runtime_drives_the_robot_over_tls_with_its_password(robot, pki, monkeypatch):
    monkeypatch.setenv("LASTMETER_ZENOH_PASSWORD", "s3cret")
    driver = ZenohRobot(runtime_config(robot, pki), VIEWS, connect_timeout_s=5.0)
    driver.connect()
    try:
        assert driver.link_ok() == (True, "")
        driver.send(Command(CommandMode.VELOCITY, 0.2, 0.0, 0.0, 0.6))
        assert wait_for(lambda: robot.received(), 3.0)
    finally:
        driver.stop()
        driver.close()


@pytest.mark.parametrize("password, ca", [("wrong", "ca.crt"), ("s3cret", "other-ca.crt")],
                         ids=["wrong-password", "untrusted-robot-certificate"])
def test_no_link_without_the_password_or_with_a_robot_the_ca_did_not_sign(robot, pki, monkeypatch, password, ca):
    monkeypatch.setenv("LASTMETER_ZENOH_PASSWORD", password)
    driver = ZenohRobot(runtime_config(robot, pki, ca=ca), VIEWS, connect_timeout_s=1.5)
    with pytest.raises(PersistentDriverError):
        driver.connect()
    driver.close()
    assert robot.received() == []


def test_an_authenticated_peer_that_is_not_the_runtime_cannot_command_the_robot(robot, pki, monkeypatch):
    monkeypatch.setenv("LASTMETER_ZENOH_PASSWORD", "other")
    viewer = open_session(ZenohConfig(robot=robot.keys.robot, connect=(robot.endpoint,),
                                      tls_root_ca=str(pki / "ca.crt"), user="viewer"))
    try:
        time.sleep(1.0)  # linked (the password is right), so only the access control stands in the way
        for _ in range(5):
            viewer.put(robot.keys.cmd_vel, b'{"mode": "velocity", "x": 0.5, "y": 0, "yaw": 0, "ttl": 0.6, "seq": 1, "stamp": 1.0}')
            time.sleep(0.1)
        assert robot.received() == []
    finally:
        viewer.close()


def test_mutual_tls_refuses_a_runtime_without_a_certificate_and_admits_one_with(pki, tmp_path, monkeypatch):
    monkeypatch.setenv("LASTMETER_ZENOH_PASSWORD", "s3cret")
    robot = SecureRobot(pki, f"test/{tmp_path.name}", mutual=True)
    try:
        bare = ZenohRobot(runtime_config(robot, pki), VIEWS, connect_timeout_s=1.5)
        with pytest.raises(PersistentDriverError):
            bare.connect()
        bare.close()
        signed = ZenohRobot(runtime_config(robot, pki, tls_certificate=str(pki / "runtime.crt"),
                                           tls_private_key=str(pki / "runtime.key"), tls_mutual=True),
                            VIEWS, connect_timeout_s=5.0)
        signed.connect()
        try:
            signed.send(Command(CommandMode.VELOCITY, 0.2, 0.0, 0.0, 0.6))
            assert wait_for(lambda: robot.received(), 3.0)
        finally:
            signed.close()
    finally:
        robot.close()


@pytest.mark.parametrize("settings, fragment", [
    ({"connect": ("tls/127.0.0.1:7448",)}, "tls_root_ca"),
    ({"listen": ("tls/127.0.0.1:7448",), "connect": (), "tls_root_ca": "ca.crt"}, "tls_certificate"),
    ({"tls_mutual": True}, "tls_mutual needs"),
    ({"access_control": True}, "users_file"),
])
def test_incomplete_security_settings_are_refused(settings, fragment):
    with pytest.raises(ValueError, match=fragment):
        ZenohConfig(**settings)


def test_a_user_without_a_password_in_the_environment_is_one_line(monkeypatch):
    from configs.errors import UserError

    monkeypatch.delenv("LASTMETER_ZENOH_PASSWORD", raising=False)
    with pytest.raises(UserError, match=r"\$LASTMETER_ZENOH_PASSWORD is empty"):
        open_session(ZenohConfig(user="runtime"))
