"""What the subcommands share: the user-error type, scenario and device arguments, signals.

``UserError`` is a problem with the user's input: ``microcmm`` prints it as one
line and exits with code 2.
"""
from __future__ import annotations

LEGS = "abc"


class UserError(Exception):
    """A problem with the user's input: printed as one clear line, exit code 2."""


def int_arg(lo: int | None = None, hi: int | None = None):
    """An argparse ``type``: an integer, also written as ``1e6`` or ``10_000``, in [lo, hi].

    The message (argparse prefixes it with ``argument --option:``) names the value and the range.
    """
    import argparse
    import math

    rng = (f" in [{lo}, {hi}]" if lo is not None and hi is not None else
           f" >= {lo}" if lo is not None else f" <= {hi}" if hi is not None else "")

    def parse(text: str) -> int:
        try:
            v = int(text.replace("_", ""))
        except ValueError:
            try:
                f = float(text)
            except ValueError:
                f = math.nan
            if not (math.isfinite(f) and f.is_integer()):
                raise argparse.ArgumentTypeError(f"must be an integer{rng}, got {text!r}") from None
            v = int(f)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be an integer{rng}, got {text!r}")
        return v

    parse.__name__ = "integer"
    return parse


def float_arg(lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
              unit: str = ""):
    """An argparse ``type``: a finite number in the range (open or closed ends)."""
    import argparse
    import math

    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    want = "a finite number" + (" " + " and ".join(parts) if parts else "") + (f" {unit}" if unit else "")

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        ok = math.isfinite(v)
        if ok and lo is not None:
            ok = v > lo if lo_open else v >= lo
        if ok and hi is not None:
            ok = v < hi if hi_open else v <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


def timeout_arg():
    """An argparse ``type`` for timeouts: finite and > 0 s (``inf`` would overflow the serial layer)."""
    return float_arg(0.0, 3600.0, lo_open=True, unit="s")


def add_scenario_args(p) -> None:
    p.add_argument("--scenario", default=None, help="scenario YAML file (default: the built-in default scenario)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. --set job.n_points=5 (repeatable)")


def add_device_args(p) -> None:
    p.add_argument("--motors", metavar="URL", default=None, help="Zaber chain (devices 1, 2, 3 = stages a, b, c)")
    p.add_argument("--lasers", metavar="URL", nargs=3, default=None, help="optoNCDT sensors of legs a, b, c")
    p.add_argument("--probe", metavar="URL", default=None, help="TP8 probe-interface relay line (modem lines)")


def add_link_args(p) -> None:
    """``--reply-timeout`` and ``--retries`` of the Zaber link (scenario ``devices.motors``)."""
    p.add_argument("--reply-timeout", type=float_arg(0.0, 60.0, lo_open=True, unit="s"), default=None, metavar="S",
                   help="Zaber reply timeout per attempt [s] (default: the scenario's devices.motors.reply_timeout, "
                   "0.2 s; raise it for a networked or slow link)")
    p.add_argument("--retries", type=int_arg(0, 20), default=None, metavar="N",
                   help="Zaber resends of a query or idempotent command after corrupt or lost bytes (default: the "
                   "scenario's devices.motors.retries, 2)")


def link_args_into(scenario, args):
    """The scenario with ``--reply-timeout`` / ``--retries`` (when given) in ``devices.motors``."""
    if getattr(args, "reply_timeout", None) is not None:
        scenario.devices.motors.reply_timeout = float(args.reply_timeout)
    if getattr(args, "retries", None) is not None:
        scenario.devices.motors.retries = int(args.retries)
    return scenario


def scenario_from_args(args):
    from diagrams.scenario import load_scenario

    return load_scenario(args.scenario, overrides=list(args.overrides))


def urls_from_args(args) -> dict:
    urls = {}
    if args.motors:
        urls["motors"] = args.motors
    if args.lasers:
        urls.update(zip(("laser_a", "laser_b", "laser_c"), args.lasers))
    if args.probe:
        urls["probe"] = args.probe
    return urls


class TermAsInterrupt:
    """SIGTERM (and SIGINT, also where a shell started us with it ignored) ends the run like Ctrl-C:
    the job stops the stages and writes its report; the emulators close their ports."""

    def __enter__(self):
        import signal

        self._old = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._raise)
            except (ValueError, OSError):  # not the main thread
                pass
        return self

    @staticmethod
    def _raise(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    def __exit__(self, *exc):
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)


