"""The ``auv-formation`` command line.

``auv-formation reproduce --out DIR [--horizon S]``
    The paper's Section 5: PPC+RSIOP, PPC+delayed, PPC+oracle and backstepping+delayed on the
    paper scenario; writes ``metrics.json``, the figures and ``report.md``.
``auv-formation simulate --scenario FILE --controller ppc|backstepping --estimator
rsiop|delayed|dead-reckoning|oracle --out DIR``
    Any scenario file; writes ``metrics.json`` and the figures.
``auv-formation compile``
    Compiles (or loads from numba's cache) every kernel once.
``auv-formation bench [--quick]``
    Times the closed-loop core and prints the figures.
``auv-formation faults --out DIR``
    Every shipped fault scenario under every reference controller: exits, IAE, recovery time.
``auv-formation train|evaluate|benchmark ...``
    The residual-RL baselines (:mod:`baselines`; ``train`` needs the ``rl`` extra).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from . import __version__, atomic

__all__ = ["main", "build_parser"]


def _positive(v: str) -> float:
    try:
        f = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from None
    if not (f > 0 and math.isfinite(f)):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {v}")
    return f


def _int_at_least(v: str, low: int) -> int:
    try:
        i = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {v!r}") from None
    if i < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {v}")
    return i


def _positive_int(v: str) -> int:
    return _int_at_least(v, 1)


#: Largest record stride [steps]: a stride past a run's length records its first instant only,
#: and the compiled kernel takes the stride as a 64-bit integer.
MAX_RECORD_EVERY = 2**31 - 1


def _record_stride(v: str) -> int:
    i = _int_at_least(v, 1)
    if i > MAX_RECORD_EVERY:
        raise argparse.ArgumentTypeError(f"must be from 1 to {MAX_RECORD_EVERY} [steps], got {v}")
    return i


def nonnegative_int(v: str) -> int:
    """An argparse type: an integer >= 0 (a seed)."""
    return _int_at_least(v, 0)


class HelpFormatter(argparse.HelpFormatter):
    """The help layout of every ``auv-formation`` command: option help as written (each says its
    unit and default); in the description and the epilog (which ends with an example) each line
    is a paragraph, wrapped, except lines indented by two spaces (commands), kept as they are."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap

        out = []
        for line in text.splitlines():
            if line.startswith("  ") or not line.strip():
                out.append(indent + line if line.strip() else "")
            else:
                out.append(
                    textwrap.fill(line, width, initial_indent=indent, subsequent_indent=indent)
                )
        return "\n".join(out)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``auv-formation`` (``train``, ``evaluate`` and ``benchmark`` are
    placeholders here: their own parsers are :func:`baselines.train.build_parser`,
    :func:`baselines.evaluate.build_parser` and :func:`baselines.benchmark.build_parser`)."""
    p = argparse.ArgumentParser(
        prog="auv-formation",
        description="Formation control of underactuated AUVs under acoustic delays.",
        epilog="Each command has its own --help (auv-formation train --help, ...).\n\n"
        "example:\n  auv-formation reproduce --out results/paper",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--version", action="version", version=f"%(prog)s {__version__}", help="print the version"
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, helptext: str, example: str) -> argparse.ArgumentParser:
        return sub.add_parser(
            name,
            help=helptext,
            description=helptext[0].upper() + helptext[1:] + ".",
            epilog="example:\n  " + example,
            formatter_class=HelpFormatter,
        )

    r = command(
        "reproduce",
        "reproduce the paper's figures and Table 5 (four runs of the paper's scenario)",
        "auv-formation reproduce --out results/paper --horizon 300",
    )
    r.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output directory (metrics.json, report.md, figures)",
    )
    r.add_argument(
        "--horizon", type=_positive, default=None, help="horizon [s] (default: the paper's 300 s)"
    )
    r.add_argument(
        "--decay",
        type=_positive,
        default=None,
        help="funnel decay rate s [1/s] (default: ControllerConfig's, 0.05)",
    )
    r.add_argument(
        "--record-every",
        type=_record_stride,
        default=1,
        help="record every k-th step of dt [steps] (default: %(default)s)",
    )
    r.add_argument("--no-figures", action="store_true", help="skip the figures (default: drawn)")
    r.add_argument("--quiet", action="store_true", help="no progress bar (default: shown)")

    s = command(
        "simulate",
        "run any scenario file in closed loop with a reference controller and an estimator",
        "auv-formation simulate --scenario paper --controller ppc-guarded --estimator rsiop "
        "--horizon 60 --out runs/sim",
    )
    s.add_argument(
        "--scenario",
        required=True,
        help="a scenario TOML file or a built-in name (paper, fault_link_outage, ...)",
    )
    s.add_argument(
        "--controller",
        type=_controller_arg,
        default="ppc",
        metavar="{" + ",".join(BUILTIN_CONTROLLERS) + "}|MODULE:CLASS",
        help="a built-in controller: the paper's PPC, PPC with the guards "
        "(pitch envelope, funnel recovery, anti-windup), backstepping, or none (zero command); "
        "or your own Python controller as package.module:Class (docs/controllers.md), imported "
        "from the current folder or the installed packages: importing it runs its code, load "
        "only code you trust (default: %(default)s)",
    )
    add_controller_flags(s)
    s.add_argument(
        "--estimator",
        choices=("rsiop", "delayed", "dead-reckoning", "oracle"),
        default="rsiop",
        help="how each AUV estimates its neighbours: the paper's RSIOP predictor, the newest "
        "delayed sample, constant-velocity extrapolation, or the true states (an upper bound) "
        "(default: %(default)s)",
    )
    s.add_argument(
        "--order",
        type=_positive_int,
        default=2,
        help="RSIOP AR order p, 1..8 (the largest order with --order-selection aic) "
        "(default: %(default)s)",
    )
    s.add_argument(
        "--order-selection",
        choices=("fixed", "aic"),
        default="fixed",
        help="RSIOP order choice: fixed p, or the paper's Akaike selection every 1 s "
        "(default: %(default)s)",
    )
    s.add_argument(
        "--out", type=Path, required=True, help="output directory (metrics.json and the figures)"
    )
    s.add_argument(
        "--horizon", type=_positive, default=None, help="horizon [s] (default: the scenario's)"
    )
    s.add_argument(
        "--decay",
        type=_positive,
        default=None,
        help="funnel decay rate s [1/s] (default: ControllerConfig's, 0.05)",
    )
    s.add_argument(
        "--seed",
        type=nonnegative_int,
        default=None,
        help="seed of the random parts (losses, jitter, Gauss-Markov currents), an integer >= 0 "
        "(default: the scenario's seed)",
    )
    s.add_argument(
        "--record-every",
        type=_record_stride,
        default=1,
        help="record every k-th step of dt [steps] (default: %(default)s)",
    )
    s.add_argument("--no-figures", action="store_true", help="skip the figures (default: drawn)")
    s.add_argument("--quiet", action="store_true", help="no progress bar (default: shown)")

    f = command(
        "faults",
        "every shipped fault scenario under every reference controller (faults.md: IAE, exits, "
        "recovery time)",
        "auv-formation faults --out runs/faults",
    )
    f.add_argument(
        "--out", type=Path, required=True, help="output directory (faults.md, faults.json)"
    )
    f.add_argument(
        "--horizon",
        type=_positive,
        default=None,
        help="horizon [s] (default: the scenarios' 300 s)",
    )

    for name, helptext in (
        ("train", "train a residual RL policy (baselines.train; needs the rl extra)"),
        ("evaluate", "evaluate a policy through the env and metrics (baselines.evaluate)"),
        ("benchmark", "RL versus the reference controllers on the tiers (baselines.benchmark)"),
    ):
        # placeholders: _main hands these commands to the baselines' own parsers
        sub.add_parser(name, help=helptext + "; see auv-formation " + name + " --help")

    c = command(
        "compile",
        "compile every kernel once (a fresh install's first run otherwise waits minutes)",
        "auv-formation compile",
    )
    c.add_argument("--quiet", action="store_true", help="print nothing but errors (default: off)")

    b = command(
        "bench",
        "time the closed-loop core and print its figures",
        "auv-formation bench --quick --repeat 3",
    )
    b.add_argument("--quick", action="store_true", help="shorter runs (default: the full timings)")
    b.add_argument(
        "--repeat",
        type=_positive_int,
        default=3,
        help="timed runs per figure, the best is kept (default: %(default)s)",
    )
    b.add_argument(
        "--out", type=Path, default=None, help="also write the figures as JSON to this file"
    )
    return p


def _load_scenario(name: str):
    """``--scenario``: a built-in name (``paper``) or a file (``./paper`` for a file named like
    a built-in), resolved as :func:`~auv_formation_env.scenario.load` resolves a ``str``."""
    from .scenario import BUILTIN, ScenarioError, load

    if name not in BUILTIN and not Path(name).exists():
        raise ScenarioError(
            f"scenario {name!r}: no such file, and not a built-in (built-ins: {list(BUILTIN)})"
        )
    return load(name)


#: The files ``simulate`` writes (patterns; older sets without a manifest are cleaned by them).
SIMULATE_FILES = (
    "metrics.json",
    "trajectories.png",
    "formation_errors.png",
    "inputs.png",
    "prediction_position.png",
    "prediction_velocity.png",
)


def _diverged_error(command: str, out: Path, gone: list[str], what: str) -> int:
    """The error line of a run set in which runs diverged (their results are written); 1."""
    print(
        f"auv-formation {command}: error: {', '.join(gone)} diverged (non-finite state or "
        f"metric, or pitch at +-90 deg); {what} in {out} cover each diverged run up to its "
        "divergence, "
        'marked "diverged"',
        file=sys.stderr,
    )
    return 1


def _cmd_reproduce(args) -> int:
    from dataclasses import replace

    from .controllers import ControllerConfig
    from .report import LEGACY_FILES, reproduce, write_outputs
    from .scenario import builtin

    scenario = builtin("paper")
    ctl = ControllerConfig()
    if args.decay is not None:
        ctl = replace(ctl, decay=args.decay)
    t0 = time.perf_counter()
    with atomic.OutputSet(args.out, "reproduce", LEGACY_FILES) as oset:  # writable: checked now
        results = reproduce(
            scenario,
            horizon=args.horizon,
            controller=ctl,
            record_every=args.record_every,
            progress=not args.quiet,
        )
        if args.horizon is not None:
            scenario = scenario.replace(horizon=args.horizon)
        doc = write_outputs(
            results, scenario, args.out, figures=not args.no_figures, output_set=oset
        )
        gone = [f"run {n} (at t = {r.diverged_at:.2f} s)" for n, r in results.items() if r.diverged]
        oset.commit({"diverged": [n for n, r in results.items() if r.diverged]})
    n_ok = sum(c["reproduced"] for c in doc["claims"])
    print(
        f"wrote {args.out}/metrics.json and {args.out}/report.md "
        f"({n_ok}/{len(doc['claims'])} claims reproduced, {time.perf_counter() - t0:.1f} s)"
    )
    if gone:
        return _diverged_error("reproduce", args.out, gone, "metrics.json and report.md")
    return 0


def add_controller_flags(parser: argparse.ArgumentParser, oracle: bool = True) -> None:
    """The command lines' options for a Python controller: ``--controller-args FILE`` and
    (with ``oracle``) ``--oracle-view``, on an ``argparse`` parser."""
    parser.add_argument(
        "--controller-args",
        type=Path,
        default=None,
        metavar="FILE",
        help="a .toml or .json table of keyword arguments for a Python controller's "
        "constructor (default: none)",
    )
    if oracle:
        parser.add_argument(
            "--oracle-view",
            action="store_true",
            help="give a Python controller the true neighbour states in its view (an upper "
            "bound; the results record it) (default: off)",
        )


#: ``simulate --controller``'s built-in names.
BUILTIN_CONTROLLERS = ("ppc", "ppc-guarded", "backstepping", "none")


def _controller_arg(text: str) -> str:
    """``--controller``: a built-in name or ``package.module:Class``."""
    from .controller_api import is_controller_spec

    if text in BUILTIN_CONTROLLERS or is_controller_spec(text):
        return text
    raise argparse.ArgumentTypeError(
        f"{text!r} is neither a built-in controller ({', '.join(BUILTIN_CONTROLLERS)}) nor a "
        "Python controller package.module:Class"
    )


def _cmd_simulate(args) -> int:
    from dataclasses import replace

    from . import plotting
    from .controllers import ControllerConfig
    from .estimators import EstimatorConfig
    from .report import json_safe
    from .runner import run

    scenario = _load_scenario(args.scenario)
    est = EstimatorConfig(
        kind=args.estimator, order=args.order, order_selection=args.order_selection
    )
    python = args.controller not in BUILTIN_CONTROLLERS
    given = [
        f
        for f, v in (
            ("--controller-args", args.controller_args),
            ("--oracle-view", args.oracle_view),
        )
        if v
    ]
    if given and not python:
        print(
            f"auv-formation simulate: error: {given[0]} is for a Python controller "
            f"(--controller package.module:Class), not the built-in {args.controller!r}",
            file=sys.stderr,
        )
        return 2
    if python and args.decay is not None:
        print(
            "auv-formation simulate: error: --decay sets a built-in controller's funnel; a Python "
            "controller is scored on Table 4's funnel",
            file=sys.stderr,
        )
        return 2
    if python:
        from .controller_api import ControllerLoadError, load_controller

        try:
            ctl = load_controller(args.controller, args.controller_args, search_cwd=True)
        except ControllerLoadError as exc:
            print(f"auv-formation simulate: error: {exc}", file=sys.stderr)
            return 2
    elif args.controller == "ppc-guarded":
        ctl = ControllerConfig.guarded()
    else:
        ctl = ControllerConfig(kind=args.controller)
    if args.decay is not None:
        ctl = replace(ctl, decay=args.decay)
    out = Path(args.out)
    with atomic.OutputSet(out, "simulate", SIMULATE_FILES) as oset:  # writable: checked now
        res = run(
            scenario,
            ctl,
            est,
            horizon=args.horizon,
            record_every=args.record_every,
            seed=args.seed,
            progress=not args.quiet,
            oracle=args.oracle_view,  # refused above unless python
        )
        if args.horizon is not None:
            scenario = scenario.replace(horizon=args.horizon)
        doc = {"run": {**res.metrics, "params": res.params, "link_names": res.links}}
        atomic.write_text(
            oset.path("metrics.json"), json.dumps(json_safe(doc), indent=1, allow_nan=False)
        )
        if not args.no_figures:
            plotting.plot_all(res, scenario, oset.staging)
        oset.commit({"diverged": ["run"] if res.diverged else []})
    m = res.metrics
    print(
        f"wrote {out}/metrics.json: IAE (x, y, z) = "
        + ", ".join("n/a" if m["iae"][a] is None else f"{m['iae'][a]:.2f}" for a in "xyz")
        + f" m s, funnel exits {m['funnel_exit_steps_total']}"
    )
    if res.diverged:
        name = f"the run of {args.scenario} ({args.controller} + {args.estimator}, at t = "
        return _diverged_error(
            "simulate", out, [name + f"{res.diverged_at:.2f} s)"], "metrics.json and the figures"
        )
    return 0


def _cmd_faults(args) -> int:
    from .fault_report import LEGACY_FILES, run_faults

    with atomic.OutputSet(args.out, "faults", LEGACY_FILES) as oset:  # writable: checked now
        rows = run_faults(args.out, horizon=args.horizon, output_set=oset)
        gone = [f"{r['scenario']}/{r['run']}" for r in rows if r["diverged"]]
        oset.commit({"diverged": gone})
    print(f"wrote {args.out}/faults.md and faults.json ({len(rows)} runs)")
    if gone:
        return _diverged_error("faults", args.out, gone, "faults.json and faults.md")
    return 0


def _cmd_baselines(command: str, rest: list[str]) -> int:
    """Thin wrappers over :mod:`baselines` (imported only here: SB3/torch stay optional)."""
    import importlib

    try:
        mod = importlib.import_module(f"baselines.{command}")
    except ImportError as exc:
        missing = getattr(exc, "name", None) or str(exc)
        print(
            f"auv-formation {command}: error: needs the rl extra ({missing} is missing): "
            "pip install torch==2.13.0 && pip install -e '.[rl]'",
            file=sys.stderr,
        )
        return 2
    prog = f"auv-formation {command}"
    return int(
        mod.main(rest, prog=prog) if "prog" in mod.main.__code__.co_varnames else mod.main(rest)
    )


def _one_line_warnings(command: str) -> None:
    """Show a :class:`~auv_formation_env.scenario.ScenarioWarning` as one line on stderr."""
    import warnings

    from .scenario import ScenarioWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, ScenarioWarning):
            print(f"auv-formation {command}: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def entry() -> int:
    """The ``auv-formation`` console script: :func:`main` in a process of its own."""
    return main()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``auv-formation``; returns the exit code: 0, 1 when a run diverged (its
    results are written, marked), 2 on bad input, 130 on Ctrl-C, 143 on SIGTERM (nothing
    written by then is left in the output directory)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    _one_line_warnings(argv[0] if argv else "")
    with _terminate_cleanly():
        try:
            return _main(argv)
        except KeyboardInterrupt:
            print(f"auv-formation {_cmd(argv)}: interrupted{_kept(argv)}", file=sys.stderr)
            return 130
        except _Terminated:
            print(f"auv-formation {_cmd(argv)}: terminated{_kept(argv)}", file=sys.stderr)
            return 143


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that output sets are dropped cleanly."""


class _terminate_cleanly:
    """SIGTERM raises :class:`_Terminated` while a command runs (the default kills at once,
    leaving a staging directory behind)."""

    def __enter__(self):
        import signal
        import threading

        self.old = None
        if threading.current_thread() is threading.main_thread():

            def on_term(signum, frame):  # noqa: ARG001 - signal handler signature
                raise _Terminated

            self.old = signal.signal(signal.SIGTERM, on_term)
        return self

    def __exit__(self, *exc):
        import signal

        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)


def _cmd(argv: list[str]) -> str:
    return argv[0] if argv else ""


def _kept(argv: list[str]) -> str:
    if argv and argv[0] in ("reproduce", "simulate", "faults", "evaluate"):
        return "; nothing was written (the output directory is as it was)"
    if argv and argv[0] == "benchmark":
        return "; finished cells are kept in the output's cells/ and reused by a rerun"
    return ""


def _main(argv: list[str]) -> int:
    from .scenario import ScenarioError

    if argv and argv[0] in ("train", "evaluate", "benchmark"):
        # the baselines parse their own arguments (their parsers know every option)
        try:
            return _cmd_baselines(argv[0], argv[1:])
        except (ScenarioError, FloatingPointError, OSError, ValueError) as exc:
            print(f"auv-formation {argv[0]}: error: {exc}", file=sys.stderr)
            return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    out = args.out if args.command in ("reproduce", "simulate", "faults") else None  # dirs
    try:
        # before any run: the results could not be written there
        if out is not None and Path(out).exists() and not Path(out).is_dir():
            parser.error(f"--out {str(out)!r} is a file, not a directory")
    except OSError as exc:  # a name too long for the file system, a path through a file, ...
        parser.error(f"--out {str(out)!r}: {exc.strerror or exc}")
    try:
        if args.command == "reproduce":
            return _cmd_reproduce(args)
        if args.command == "simulate":
            return _cmd_simulate(args)
        if args.command == "faults":
            return _cmd_faults(args)
        if args.command == "compile":
            from .warmup import compile_all

            compile_all(verbose=not args.quiet)
            return 0
        if args.command == "bench":
            from .bench import run_benchmark

            run_benchmark(quick=args.quick, repeat=args.repeat, out=args.out)
            return 0
    except (ScenarioError, FloatingPointError, OSError, ValueError) as exc:
        print(f"auv-formation {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 1  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":  # pragma: no cover
    sys.exit(entry())
