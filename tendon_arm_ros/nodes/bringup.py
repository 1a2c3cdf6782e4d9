"""Start the arm stack: mock hardware (or a real port), driver, fk and ik.

By default every node runs in its own process, because the driver's control loop
must not share a GIL with IK solves (docs/ros.md has the jitter measured both
ways).  ``--compose`` runs them all in this process on one MultiThreadedExecutor;
``--port DEVICE`` drives a real serial device instead of the mock.  Ctrl-C or
SIGTERM stops every child: ik, fk, driver, then the mock, each given SIGINT,
then SIGTERM, then SIGKILL after a deadline.  A child that exits on its own is
respawned like launch's ``respawn`` (back-off 1 s doubling to 10 s, at most
``--respawn-limit`` times), so a dead mock comes back and the driver's reconnect
is what a user sees (its motors stay off until ``enable``).

    bringup [--namespace /tendon_arm] [--port /dev/ttyACM0] [--compose]
            [--arm-file arm.yaml] [--params-file extra.yaml ...] [-p node:name:=value ...]
            [--respawn-limit 5] [--respawn-delay 1.0]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tendon_arm_ros.interfaces import NAMESPACE
from tendon_arm_ros.model.arm_file import config_dir

STOP_ORDER = ("ik_node", "fk_node", "driver_node", "mock_hardware_node")


@dataclass
class NodeSpec:
    """One node of the stack: where its main() and class live, and its parameters."""

    name: str                      # node and console-script name
    module: str                    # tendon_arm_ros.nodes.<module>
    class_name: str                # rclpy Node subclass, for --compose
    params_files: list[Path] = field(default_factory=list)
    params: dict[str, object] = field(default_factory=dict)
    #: parameters a respawned process gets on top of ``params``
    respawn_params: dict[str, object] = field(default_factory=dict)


def _ros_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


@dataclass
class StackConfig:
    namespace: str = NAMESPACE
    port: str | None = None        # a real device; None = start the mock on a pty
    arm_file: str = ""
    params_files: list[Path] = field(default_factory=list)
    overrides: dict[str, dict[str, object]] = field(default_factory=dict)  # node → params
    nodes: tuple[str, ...] = ("mock_hardware_node", "driver_node", "fk_node", "ik_node")
    link_dir: Path | None = None   # where the mock's pty symlink goes

    def specs(self) -> list[NodeSpec]:
        cfg = config_dir()
        link = str(self.pty_link)
        port = self.port or link
        table = {
            "mock_hardware_node": NodeSpec(
                "mock_hardware_node", "mock_hardware_node", "MockHardwareNode",
                params={"port_link": link, "arm_file": self.arm_file}),
            # a respawned driver (it died, its motors were stopped by the device's
            # watchdog) comes back active with its motors off: nothing moves until enable
            "driver_node": NodeSpec(
                "driver_node", "driver_node", "DriverNode",
                [p for p in [cfg / "driver.yaml"] if p.is_file()],
                {"port": port, "autostart": True}, {"enable_on_activate": False}),
            "fk_node": NodeSpec("fk_node", "fk_node", "FkNode", [cfg / "fk.yaml"],
                                {"arm_file": self.arm_file}),
            "ik_node": NodeSpec("ik_node", "ik_node", "IkNode", [cfg / "ik.yaml"],
                                {"arm_file": self.arm_file}),
        }
        specs = []
        for name in self.nodes:
            if name == "mock_hardware_node" and self.port:
                continue
            spec = table[name]
            spec.params_files = [*spec.params_files, *self.params_files]
            spec.params.update(self.overrides.get(name, {}))
            specs.append(spec)
        return specs

    @property
    def pty_link(self) -> Path:
        if self.link_dir is None:
            self.link_dir = Path(tempfile.mkdtemp(prefix="tendon_arm_"))
        self.link_dir.mkdir(parents=True, exist_ok=True)
        return self.link_dir / "mcu"

    def ros_args(self, spec: NodeSpec, respawn: bool = False) -> list[str]:
        args = ["--ros-args", "-r", f"__ns:={self.namespace}"]
        for f in spec.params_files:
            args += ["--params-file", str(f)]
        params = {**spec.params, **(spec.respawn_params if respawn else {})}
        for k, v in params.items():
            args += ["-p", f"{k}:={_ros_value(v)}"]
        return args


def _load_libc():
    with contextlib.suppress(OSError):
        import ctypes

        return ctypes.CDLL(None)
    return None


_LIBC = _load_libc()  # loaded before any fork: the child must not dlopen


def _die_with_parent() -> None:
    """In the child, before exec: get SIGTERM if the parent dies (even by SIGKILL)."""
    if _LIBC is not None and sys.platform.startswith("linux"):
        _LIBC.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


@dataclass(frozen=True)
class RespawnPolicy:
    """Restart a child that exits, like launch's ``respawn``: after ``delay`` seconds,
    doubling with every restart of that child up to ``max_delay``, at most ``limit``
    restarts per child (0 = never restart)."""

    limit: int = 5
    delay: float = 1.0
    max_delay: float = 10.0

    def delay_after(self, restarts: int) -> float:
        return min(self.delay * 2.0 ** restarts, self.max_delay)


class Stack:
    """The stack as child processes; a context manager that always stops them."""

    def __init__(self, config: StackConfig, *, env: dict[str, str] | None = None,
                 log_dir: Path | str | None = None, stop_timeout: float = 8.0,
                 respawn: RespawnPolicy | None = None) -> None:
        self.config = config
        self.respawn = respawn or RespawnPolicy(limit=0)
        self.restarts: dict[str, int] = {}
        self._specs: dict[str, NodeSpec] = {}
        self._due: dict[str, float] = {}  # child -> monotonic time of its restart
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.stop_timeout = stop_timeout
        self.children: dict[str, subprocess.Popen] = {}
        self._logs: list = []

    def command(self, spec: NodeSpec, respawn: bool = False) -> list[str]:
        code = (f"import sys; from tendon_arm_ros.nodes.{spec.module} import main; "
                "sys.exit(main())")
        return [sys.executable, "-c", code, *self.config.ros_args(spec, respawn)]

    def start(self) -> Stack:
        specs = self.config.specs()
        try:
            for spec in specs:
                if spec.name == "driver_node" and not self.config.port:
                    self._wait_for_pty()
                self._spawn(spec)
        except BaseException:
            self.stop()
            raise
        return self

    def _spawn(self, spec: NodeSpec) -> None:
        self._specs[spec.name] = spec
        out = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            # appended: a respawned child's log follows its predecessor's
            mode = "a" if spec.name in self.restarts else "w"
            out = open(self.log_dir / f"{spec.name}.log", mode)  # noqa: SIM115 (closed in stop)
            self._logs.append(out)
        self.children[spec.name] = subprocess.Popen(
            self.command(spec, respawn=spec.name in self.restarts), env=self.env,
            stdout=out, stderr=subprocess.STDOUT if out else None, start_new_session=True,
            preexec_fn=_die_with_parent)
        verb = "respawned" if spec.name in self.restarts else "started"
        print(f"bringup: {verb} {spec.name} (pid {self.children[spec.name].pid})",
              file=sys.stderr, flush=True)

    def _wait_for_pty(self, timeout: float = 30.0) -> None:
        link = self.config.pty_link
        deadline = time.monotonic() + timeout
        mock = self.children.get("mock_hardware_node")
        while not link.exists():
            if mock is not None and mock.poll() is not None:
                raise RuntimeError(f"mock_hardware_node exited ({mock.returncode}) before "
                                   f"opening its pty {link}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the mock's pty {link} did not appear within {timeout} s")
            time.sleep(0.05)

    def exited(self) -> dict[str, int]:
        """Children that have stopped, with their exit codes."""
        return {n: p.returncode for n, p in self.children.items() if p.poll() is not None}

    def supervise(self) -> dict[str, int]:
        """Respawn children that exited, within the policy; call it periodically.

        Returns the children that exited and will not be restarted (their limit is
        reached), with their exit codes; empty while the stack is whole or recovering.
        """
        now = time.monotonic()
        given_up: dict[str, int] = {}
        for name, code in self.exited().items():
            restarts = self.restarts.get(name, 0)
            if restarts >= self.respawn.limit:
                given_up[name] = code
                continue
            if name not in self._due:
                delay = self.respawn.delay_after(restarts)
                self._due[name] = now + delay
                print(f"bringup: {name} exited with {code}; respawning in {delay:g} s "
                      f"(restart {restarts + 1} of {self.respawn.limit})", file=sys.stderr,
                      flush=True)
            elif now >= self._due[name]:
                del self._due[name]
                self.restarts[name] = restarts + 1
                self._spawn(self._specs[name])
        return given_up

    def stop(self) -> dict[str, int]:
        """Stop every child (SIGINT, then SIGTERM, then SIGKILL); their exit codes."""
        order = [n for n in STOP_ORDER if n in self.children]
        for name in order:
            proc = self.children[name]
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGINT)
            # stop one at a time so that the driver is gone before its hardware
            self._reap(proc, self.stop_timeout / 2)
        for name in order:
            self._reap(self.children[name], self.stop_timeout / 2)
        for f in self._logs:
            f.close()
        self._logs.clear()
        if self.config.link_dir is not None:
            _cleanup_dir(self.config.link_dir)
        return {n: p.returncode for n, p in self.children.items()}

    @staticmethod
    def _reap(proc: subprocess.Popen, timeout: float) -> None:
        for sig in (None, signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                return
            if sig is not None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=timeout)

    def __enter__(self) -> Stack:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run_composed(config: StackConfig, stop: threading.Event) -> int:
    """All nodes in this process, one MultiThreadedExecutor, until ``stop`` is set."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from rclpy.parameter import Parameter

    args = ["--ros-args"]
    specs = config.specs()
    for spec in specs:
        for f in spec.params_files:
            args += ["--params-file", str(f)]
    rclpy.init(args=args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    executor = MultiThreadedExecutor(num_threads=6)
    nodes = []
    try:
        for spec in specs:
            if spec.name == "driver_node" and not config.port:
                deadline = time.monotonic() + 30
                while not config.pty_link.exists() and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
            cls = getattr(importlib.import_module(f"tendon_arm_ros.nodes.{spec.module}"),
                          spec.class_name)
            node = cls(namespace=config.namespace, parameter_overrides=[
                Parameter(k, value=v) for k, v in spec.params.items()])
            nodes.append(node)
            executor.add_node(node)
            print(f"bringup: composed {spec.name}", file=sys.stderr, flush=True)
        spinner = threading.Thread(target=_spin_quietly, args=(executor,), daemon=True)
        spinner.start()
        while not stop.wait(0.1) and spinner.is_alive():
            pass
    except ExternalShutdownException:
        pass
    finally:
        for node in reversed(nodes):
            with contextlib.suppress(Exception):
                executor.remove_node(node)
                node.destroy_node()
        executor.shutdown(timeout_sec=5.0)
        rclpy.try_shutdown()
    return 0


def _spin_quietly(executor) -> None:
    from rclpy.executors import ExternalShutdownException

    with contextlib.suppress(ExternalShutdownException):
        executor.spin()


def _parse_overrides(items: Sequence[str]) -> dict[str, dict[str, object]]:
    import yaml

    out: dict[str, dict[str, object]] = {}
    for item in items:
        node, sep, rest = item.partition(":")
        key, sep2, value = rest.partition(":=")
        if not (sep and sep2 and node and key):
            raise SystemExit(f"bringup: -p {item!r} is not node:name:=value")
        out.setdefault(node, {})[key] = yaml.safe_load(value)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bringup", description=__doc__.split("\n\n")[0])
    p.add_argument("--namespace", default=NAMESPACE, help="ROS namespace (default %(default)s)")
    p.add_argument("--port", metavar="DEVICE",
                   help="a real serial device (or pyserial URL) instead of the mock hardware")
    p.add_argument("--compose", action="store_true",
                   help="run all nodes in this process on one MultiThreadedExecutor")
    p.add_argument("--arm-file", default="", help="arm YAML for every node (default Table I)")
    p.add_argument("--params-file", action="append", default=[], type=Path,
                   help="extra ros__parameters YAML for the nodes (repeatable)")
    p.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                   help="set one parameter of one node, e.g. ik_node:speed:=0.1")
    p.add_argument("--log-dir", type=Path, help="write each child's output to DIR/<node>.log")
    p.add_argument("--respawn-limit", type=int, default=5, metavar="N",
                   help="restart a node that exits at most N times (0 = stop the stack "
                        "instead; default %(default)s); not with --compose")
    p.add_argument("--respawn-delay", type=float, default=1.0, metavar="S",
                   help="first restart after S seconds, doubling per restart up to 10 s "
                        "(default %(default)s)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    raw = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(remove_ros_args(["bringup", *raw])[1:])
    config = StackConfig(namespace=args.namespace, port=args.port, arm_file=args.arm_file,
                         params_files=list(args.params_file),
                         overrides=_parse_overrides(args.param))
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        print(f"bringup: {signal.Signals(signum).name}, shutting down", file=sys.stderr,
              flush=True)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if args.compose:
        try:
            return run_composed(config, stop)
        finally:
            if config.link_dir is not None:
                _cleanup_dir(config.link_dir)
    stack = Stack(config, log_dir=args.log_dir, respawn=RespawnPolicy(
        limit=args.respawn_limit, delay=args.respawn_delay))
    try:
        stack.start()
        print("bringup: stack up; Ctrl-C to stop", file=sys.stderr, flush=True)
        while not stop.wait(0.2):
            dead = stack.supervise()
            if dead:
                print(f"bringup: {', '.join(f'{n} exited with {c}' for n, c in dead.items())}"
                      f" and is not respawned ({args.respawn_limit} restarts allowed); "
                      "stopping the rest", file=sys.stderr, flush=True)
                return 1
        return 0
    except RuntimeError as exc:
        print(f"bringup: {exc}", file=sys.stderr)
        return 1
    finally:
        codes = stack.stop()
        print("bringup: stopped " + ", ".join(f"{n} ({c})" for n, c in codes.items()),
              file=sys.stderr, flush=True)


def _cleanup_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        for p in path.iterdir():
            p.unlink()
        path.rmdir()


if __name__ == "__main__":
    sys.exit(main())
