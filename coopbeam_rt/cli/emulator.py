"""``coopbeam-rt emulator serve``: the rig emulator in real time behind an NI-DAQmx gRPC server.

Then ``--backend ni --daq grpc://127.0.0.1:PORT`` (``hal.backends.ni.NiIO``) drives the
emulated rig through the unmodified ``nidaqmx`` package, exactly as it drives the real USB-6211s.
The first line on stdout says where it listens::

    coopbeam-rt emulator: listening on grpc://127.0.0.1:40123 (devices Dev1, Dev2; dt 0.001 s; held pose)

Tests reach the control channel (faults, e-stop, true state) on the same port
(``hal.emulator_control.ControlClient``). SIGINT / SIGTERM stop it cleanly: tasks cleared, every
output at its stopped level, a last line with the final motor voltages, exit 0.

Also runnable as ``python -m coopbeam_rt.cli.emulator serve ...``.
"""

from __future__ import annotations

import argparse
import gc
import signal
import sys
import threading
from typing import Any, Optional, Sequence

from coopbeam_rt.cli.argtypes import positive_float
from coopbeam_rt.errors import UserError

DEFAULT_CONFIG = "config/rig.yaml"


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number 0..65535, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 0..65535, got {text!r}")
    return v



def _pose(text: str) -> list[list[float]]:
    try:
        vals = [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        vals = []
    if len(vals) != 6:
        raise argparse.ArgumentTypeError(f"expected 6 joint angles in rad 'q11,q12,q13,q21,q22,q23', got {text!r}")
    return [vals[:3], vals[3:]]


def _add_arguments(serve: argparse.ArgumentParser) -> None:
    serve.add_argument("--config", default=DEFAULT_CONFIG, metavar="FILE",
                       help=f"rig config with a wiring section (default: {DEFAULT_CONFIG})")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1)")
    serve.add_argument("--port", type=_port, default=0, metavar="N",
                       help="TCP port (default 0: pick a free one; the first output line says which)")
    serve.add_argument("--dt", type=positive_float, default=None, metavar="S",
                       help="emulator period in s (default: simulation.dt_s of the config)")
    serve.add_argument("--plant", choices=("auto", "rig", "held"), default="auto",
                       help="rig: the full plant (sim_rig.rig), at rest at the start pose; held: joints "
                       "held at the pose, nothing integrated, for I/O latency measurements only; auto "
                       "(default): rig")
    serve.add_argument("--pose", type=_pose, default=None, metavar="Q",
                       help="start pose as 6 joint angles (rad, arm 1 then arm 2): the rig plant starts at "
                       "rest there (arm 2 must agree with arm 1's forward kinematics within 1 mm), a held "
                       "plant holds them; default: the inverse kinematics of simulation.initial_midpoint")
    serve.add_argument("--server", choices=("sync", "aio"), default="sync",
                       help="grpc.server with a thread pool (default) or grpc.aio")
    serve.add_argument("--workers", type=int, default=2, metavar="N",
                       help="RPC threads of the sync server (default 2, one per device)")


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add ``emulator serve``."""
    parser = subparsers.add_parser(
        "emulator",
        help="the rig emulator as an NI-DAQmx gRPC server (HIL)",
        description="Run the rig emulator in real time behind the NiDAQmx gRPC service, so the ni "
        "backend drives it through the nidaqmx package (--daq grpc://HOST:PORT).",
    )
    sub = parser.add_subparsers(title="emulator commands", dest="emulator_command", metavar="COMMAND")
    serve = sub.add_parser("serve", help="serve the emulated USB-6211s over gRPC until SIGINT/SIGTERM",
                           description="Serve the emulated USB-6211s over gRPC until SIGINT/SIGTERM.")
    _add_arguments(serve)
    serve.set_defaults(func=run)
    parser.set_defaults(func=lambda args: _no_command(parser))


def _no_command(parser: argparse.ArgumentParser) -> int:
    parser.print_help(sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM; exit 0 after a clean stop."""
    from coopbeam_rt.configuration import ConfigError, load_config

    try:
        cfg = load_config(args.config)
    except ConfigError:
        raise
    except OSError as exc:
        raise UserError(f"{args.config}: {exc.strerror or exc}") from None
    if cfg.wiring is None:
        raise UserError(f"{args.config}: no wiring section: the emulator needs the channel map")
    if args.workers < 1:
        raise UserError(f"--workers: expected at least 1, got {args.workers}")

    from sim_rig.daq.grpc import EmulatorServer, HeldPose
    from sim_rig.rig import PoseError

    try:
        server = EmulatorServer(cfg, host=args.host, port=args.port, dt_s=args.dt, plant=args.plant,
                                pose=args.pose, flavour=args.server, workers=args.workers)
    except PoseError as exc:
        raise UserError(f"--pose: {exc}") from None
    try:
        port = server.start()
    except (OSError, RuntimeError) as exc:
        raise UserError(f"cannot listen on {args.host}:{args.port}: {exc}") from None

    # everything built so far (config, plant, harness, stubs) moves to the permanent generation:
    # the collector then only walks what the RPCs allocate, so its pauses stay short
    gc.collect()
    gc.freeze()
    done = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        done.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    host = f"[{args.host}]" if ":" in args.host else args.host
    plant = "held pose" if isinstance(server.emulator.plant, HeldPose) else "rig plant"
    print(f"coopbeam-rt emulator: listening on grpc://{host}:{port} (devices "
          f"{', '.join(server.harness.system.device_names)}; dt {server.emulator.dt_s:g} s; {plant})", flush=True)
    warned = False
    try:
        while not done.wait(0.5):
            if server.emulator.error is not None and not warned:
                warned = True
                print(f"coopbeam-rt emulator: the plant failed ({server.emulator.error!r}); joints held "
                      "where they were, the DAQs keep serving", file=sys.stderr, flush=True)
    finally:
        final = server.stop()
        for s, h in previous.items():
            signal.signal(s, h)
    volts = final["motor_voltage_v"]
    print(f"coopbeam-rt emulator: stopped after {final['ticks']} periods ({final['slips']} dropped); "
          f"outputs at their stopped levels, motor voltages {volts}", flush=True)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m coopbeam_rt.cli.emulator serve ...`` (before it is registered in the CLI)."""
    parser = argparse.ArgumentParser(prog="coopbeam-rt emulator")
    sub = parser.add_subparsers(dest="emulator_command", metavar="COMMAND")
    serve = sub.add_parser("serve", help="serve the emulated USB-6211s over gRPC")
    _add_arguments(serve)
    serve.set_defaults(func=run)
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args))
    except UserError as exc:
        for line in str(exc).splitlines() or ["(no message)"]:
            print(f"coopbeam-rt: error: {line}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
