"""The ``cartpend`` command line (interfaces.md, "Command line"): argparse in one place.

    cartpend sim CONFIG [--duration S] [--set NAME=VALUE ...] [--out DIR]
    cartpend run CONFIG [--duration S] [--mode lockstep|realtime] [--no-attacker]
                 [--no-detector] [--external NODE ...] [--set ...] [--out DIR]
    cartpend analyze BAG [--out DIR]
    cartpend compare RUN_DIR RUN_DIR ... [--out DIR]
    cartpend design CONFIG [--decay RATE] [--json] [--set ...] [--l-pinv]
    cartpend sweep CONFIG --vary NAME=SPEC ... [--samples N] [--seed S] [--scheduler URL]
                   [--group-by NAME ...] [--attack-free] [--out DIR]

Each subcommand is a typed ``cmd_<name>(args) -> int``; heavy imports (cvxpy, matplotlib,
rclpy, numba) happen inside the command that needs them, so ``cartpend --help`` is instant.
``sim``, ``run``, ``analyze``, ``compare`` and ``sweep`` hand the parsed namespace to their
implementation (``sim.run_sim``, ``graph.run_graph``, ``analysis.bag.analyze_bag``,
``analysis.compare.compare_runs``, ``sweep.run_sweep``). The namespace carries the option names
below as attributes (``config``, ``bag``, ``runs``, ``out``, ``duration``, ``mode``, ``set``,
``vary``, ``samples``, ``seed``, ``scheduler``, ``keep_tables``, ``graph``) and, for commands with
``--set``, ``overrides``: the ``--set`` values parsed into ``{name: value}``.

Exit codes: 0 done; 1 the run failed (any other :class:`CartpendError`); 2 bad input (argument
errors, a missing or unreadable file, :class:`InputError` such as ConfigError and BagError), with
one line ``error: ...`` on stderr and no traceback; 130 after Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, NoReturn

from cartpend_ros.core.errors import CartpendError, InputError
from cartpend_ros.core.topology import CONTROLLER, EFFORT, PROCESS_NODES, Graph

if TYPE_CHECKING:
    from cartpend_ros.core.design import DesignResult
    from cartpend_ros.core.params import Experiment

PROG = 'cartpend'


class _UsageError(Exception):
    """An argparse error, turned into exit code 2 by :func:`main`."""

    def __init__(self, message: str, prog: str) -> None:
        super().__init__(message)
        self.prog = prog


class _UnavailableError(Exception):
    """The module behind a command is not part of this build: exit 1."""

    def __init__(self, command: str) -> None:
        super().__init__(f"'cartpend {command}' is not available in this build")


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line, not a usage dump (subparsers inherit it)."""

    def error(self, message: str) -> NoReturn:
        raise _UsageError(message, self.prog)


# --- argument types: the message names the value and the rule ------------------------------


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} is not a finite number')
    return value


def _positive_float(text: str) -> float:
    value = _float(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f'{text!r} must be > 0')
    return value


def _nonnegative_float(text: str) -> float:
    value = _float(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f'{text!r} must be >= 0')
    return value


def _int(text: str, lo: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
    if value < lo:
        raise argparse.ArgumentTypeError(f'{text!r} must be >= {lo}')
    return value


def _positive_int(text: str) -> int:
    return _int(text, 1)


def _nonnegative_int(text: str) -> int:
    return _int(text, 0)


def _assignment(text: str) -> str:
    name, sep, _ = text.partition('=')
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f'{text!r} is not NAME=VALUE')
    return text


# --- the parser -------------------------------------------------------------------------------


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument('--set', metavar='NAME=VALUE', dest='set', action='append', default=[],
                   type=_assignment,
                   help='override one parameter of the experiment (repeatable). NAME is '
                        'node.param for a node\'s own (ismc_controller.c2=2.0, '
                        'fdi_attacker.attack.type=none) or a shared name (dt=0.0005, '
                        'robot.m_c=20.0); VALUE is typed as in the file (floats with a '
                        'decimal point, lists as [a, b]). An unknown NAME is an error')


def _add_out(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument('--out', metavar='DIR', default=None,
                   help=f'output directory, created; an existing non-empty one is never '
                        f'overwritten (default: {default})')


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument('config', metavar='CONFIG',
                   help='experiment file (YAML, a ROS 2 parameters file), e.g. '
                        'config/paper.yaml')


def _add_duration(p: argparse.ArgumentParser) -> None:
    p.add_argument('--duration', metavar='S', type=_positive_float, default=None,
                   help='run length in s, a whole multiple of dt (default: the experiment\'s '
                        'duration)')


def build_parser() -> argparse.ArgumentParser:
    """The whole ``cartpend`` parser (one place for every option)."""
    parser = _Parser(
        prog=PROG,
        description='Attacked-actuator experiments on a cart-pendulum robot: offline '
                    'simulation, the ROS 2 graph, bag analysis, LMI gain design and sweeps.',
        epilog='exit codes: 0 done, 1 the run failed, 2 bad input, 130 interrupted. '
               "'cartpend COMMAND --help' describes a command.")
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True,
                                parser_class=_Parser)
    run_dir = 'runs/<UTC time>-<config name>/'

    p = sub.add_parser('sim', help='run the closed loop offline (core, no ROS)',
                       description='Simulate the experiment offline with the core loop (no '
                                   'ROS) and write a run directory: config.yaml, table.csv, '
                                   'metrics.json, figures/, report.md.')
    _add_config(p)
    _add_duration(p)
    _add_set(p)
    _add_out(p, run_dir)

    p = sub.add_parser('run', help='run the whole ROS 2 graph, record it, analyse the bag',
                       description='Start the ROS 2 graph (plant, ismc_controller, '
                                   'fdi_attacker, attack_detector, recorder), record every '
                                   'topic to an MCAP '
                                   'bag, stop the nodes in order and analyse the bag into a '
                                   'run directory (with bag/).')
    _add_config(p)
    _add_duration(p)
    p.add_argument('--mode', choices=('lockstep', 'realtime'), default=None,
                   help='lockstep: simulation time, bit-for-bit equal to sim; realtime: the '
                        'plant steps on a 1/dt wall-clock timer (default: the experiment\'s '
                        'mode)')
    remap = ' '.join(Graph.of(attacker=False).remap_args(CONTROLLER.name))
    p.add_argument('--no-attacker', action='store_true',
                   help=f'run without the fdi_attacker: the controller publishes {EFFORT.name} '
                        f'itself ({remap})')
    p.add_argument('--no-detector', action='store_true',
                   help='run without the attack_detector node (recorded as '
                        'attack_detector.enabled: false; its table columns are NaN); also '
                        'when the experiment says attack_detector.enabled: false, and with '
                        '--external')
    seats = [n.name for n in PROCESS_NODES if n.contract]
    p.add_argument('--external', metavar='NODE', action='append', default=[], choices=seats,
                   help=f'leave the seat of NODE ({", ".join(seats)}; repeatable) to an outside '
                        'node: the rest of the graph starts, prints the ROS domain and the '
                        "seat's contract (README, \"Seats for outside nodes\"), and waits until "
                        'the DDS graph shows a node there (no handshake needed from it)')
    _add_set(p)
    _add_out(p, run_dir)

    p = sub.add_parser('analyze', help='analyse a bag the recorder wrote',
                       description='Offline analysis of a bag written by the recorder: the '
                                   'run table, metrics, figures and report.')
    p.add_argument('bag', metavar='BAG', help='bag directory (rosbag2, MCAP storage)')
    _add_out(p, '<bag name>-analysis/ beside the bag')

    p = sub.add_parser('compare', help='tabulate and overlay several runs',
                       description='Tabulate the metrics of several run directories and '
                                   'overlay their figures.')
    p.add_argument('runs', metavar='RUN_DIR', nargs='+',
                   help='run directories written by sim, run or analyze (two or more)')
    _add_out(p, 'runs/<UTC time>-compare/')

    p = sub.add_parser('design', help='solve the LMI (55) for the gain C',
                       description='Solve the LMI (55)-(56) for the state-feedback gain C of '
                                   'the experiment\'s nominal error system; print C, L B and '
                                   'the poles of A + BC. A warning (stderr) flags an L B so '
                                   'small that the sliding variable barely sees the control.')
    _add_config(p)
    p.add_argument('--decay', metavar='RATE', type=_nonnegative_float, default=0.0,
                   help='decay-rate margin mu in 1/s: every pole of A + BC gets real part '
                        '<= -RATE (default: 0, stability only)')
    p.add_argument('--gain-bound', metavar='G', type=_positive_float, default=1.0e3,
                   help='impose ||C||_2 <= G (a sufficient condition; default: 1000)')
    p.add_argument('--l-pinv', action='store_true',
                   help='report L B for L = B^+ (L B = 1) instead of the experiment\'s L')
    p.add_argument('--solver', choices=('CLARABEL', 'SCS'), type=str.upper, default=None,
                   help='cvxpy solver (default: CLARABEL, falling back to SCS)')
    p.add_argument('--json', action='store_true',
                   help='print one JSON object: C, LB, poles ([re, im] pairs), decay, L, '
                        'L_pinv, LB_pinv, solver, warning, gain_bound, margin, solve_time')
    _add_set(p)

    p = sub.add_parser('sweep', help='run a design of experiments through the batch core',
                       description='Vary parameters over a grid or a random design, simulate '
                                   'every sample with the batch core (locally or on a Dask '
                                   'cluster) and tabulate the metrics.')
    _add_config(p)
    p.add_argument('--vary', metavar='NAME=SPEC', action='append', required=True,
                   type=_assignment,
                   help='a parameter to vary (repeatable): NAME as for --set, or one element '
                        'of a list as NAME[i] (fdi_attacker.attack.W[1]); SPEC a list [a, b, '
                        '...] (typed as in the file), lin(a, b, n) (n values from a to b), '
                        'log(a, b, n) (n values from a > 0 to b > 0, evenly spaced in log), '
                        'or a distribution uniform(a, b) | normal(mu, sigma) (needs '
                        '--samples). Lists and ranges span a grid (cartesian product, the '
                        'first --vary slowest); the --samples random points are crossed with '
                        "it. Quote it: --vary 'ismc_controller.C[0]=lin(-2.0, 0.0, 5)' "
                        '(docs/sweep.md)')
    p.add_argument('--samples', metavar='N', type=_positive_int, default=None,
                   help='number of random points drawn from the distributions, crossed with '
                        'any grid; required with a distribution, refused without one')
    p.add_argument('--seed', metavar='S', type=_nonnegative_int, default=None,
                   help='seed of the random points: point r is drawn from '
                        'SeedSequence(entropy=S, spawn_key=(r,)) (default: the experiment\'s '
                        'seed)')
    p.add_argument('--scheduler', metavar='URL', default=None,
                   help='Dask scheduler address tcp://HOST:PORT: run the chunks on that '
                        'cluster (default: in this process, on every core)')
    p.add_argument('--keep-tables', action='store_true',
                   help='also write each sample\'s run table to tables/sample_<i>.csv '
                        '(default: metrics only)')
    p.add_argument('--graph', metavar='K', type=_nonnegative_int, default=0,
                   help='also replay K samples (spread evenly over the sweep) through the ROS '
                        '2 graph and check every column against the offline run to 1e-9; '
                        'exit 1 if one differs (default: 0)')
    p.add_argument('--only', metavar='I', type=_nonnegative_int, action='append',
                   default=None,
                   help='run only sample I of the design (repeatable), with the values and '
                        'seeds it has in the full sweep')
    p.add_argument('--no-lambda', action='store_true',
                   help='skip lambda_min(M) (about 2x faster; lambda_min_M_* and '
                        'theorem1_fraction become NaN)')
    p.add_argument('--group-by', metavar='NAME', action='append', default=None,
                   help='a grid axis (a --vary NAME with a list or range; repeatable) whose '
                        'values define the groups of statistics.csv and summary.md: mean and '
                        '95 %% confidence interval per group (default: the grid cells when '
                        'there are random points, else one group)')
    p.add_argument('--attack-free', action='store_true',
                   help='also run every sample with fdi_attacker.attack.type=none and add '
                        '<metric>_vs_attack_free, the ratio to that run, for the error, '
                        'energy and chattering metrics (twice the simulation)')
    p.add_argument('--detection', action='store_true',
                   help='run the attack detector (attack_detector section) over every sample: '
                        'its metrics join samples.csv; roc.csv, detection.json and the ROC and '
                        'delay figures from the attack-free runs (--attack-free twins, samples '
                        'without attack) and the attacked ones, per attack type')
    p.add_argument('--calibrate', metavar='RATE', type=_positive_float, default=None,
                   help='with --detection implied: the thresholds of each test for RATE false '
                        'alarms per hour on the attack-free runs, with their 95 %% interval '
                        '(detection.json, summary.md)')
    _add_duration(p)
    _add_set(p)
    _add_out(p, 'runs/<UTC time>-sweep/')
    return parser


# --- helpers shared by the commands -------------------------------------------------------------


def _readable_file(path: str, what: str) -> None:
    """Raise InputError naming ``path`` unless it is a readable regular file."""
    p = Path(path)
    if not p.exists():
        raise InputError(f'{what} {path!r} does not exist')
    if not p.is_file():
        raise InputError(f'{what} {path!r} is not a file')
    if not os.access(p, os.R_OK):
        raise InputError(f'{what} {path!r} is not readable')


def _require(module: str, command: str) -> ModuleType:
    """Import ``module``; :class:`_UnavailableError` if it (not one of its imports) is absent."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        name = exc.name or ''
        if name and (name == module or module.startswith(name + '.')):
            raise _UnavailableError(command) from None
        raise


def _overrides(assignments: Sequence[str], command: str) -> dict[str, Any]:
    """``--set`` values parsed by the experiment loader's rules; a name given twice is an error."""
    experiment = _require('cartpend_ros.experiment', command)
    out: dict[str, Any] = {}
    for text in assignments:
        name, value = experiment.parse_override(text)
        if name in out:
            raise InputError(f'--set {name} is given twice')
        out[name] = value
    return out


def load_config(args: argparse.Namespace) -> Experiment:
    """The experiment of ``args.config`` with the ``--set`` overrides (validated by the loader)."""
    _readable_file(args.config, 'experiment file')
    args.overrides = _overrides(args.set, args.command)
    experiment = _require('cartpend_ros.experiment', args.command)
    exp: Experiment = experiment.load_experiment(args.config, overrides=args.overrides or None)
    return exp


def _dispatch(args: argparse.Namespace, module: str, function: str) -> int:
    """Call ``module.function(args)`` after the common checks; returns its exit code."""
    if hasattr(args, 'config'):
        _readable_file(args.config, 'experiment file')
    target = getattr(_require(module, args.command), function, None)
    if target is None:
        raise _UnavailableError(args.command)
    if hasattr(args, 'set'):
        args.overrides = _overrides(args.set, args.command)
    return int(target(args))


# --- the commands -----------------------------------------------------------------------------


def cmd_sim(args: argparse.Namespace) -> int:
    """``cartpend sim``: the closed loop offline; :func:`cartpend_ros.sim.run_sim`."""
    return _dispatch(args, 'cartpend_ros.sim', 'run_sim')


def cmd_run(args: argparse.Namespace) -> int:
    """``cartpend run``: the ROS 2 graph; :func:`cartpend_ros.graph.run_graph`."""
    return _dispatch(args, 'cartpend_ros.graph', 'run_graph')


def cmd_analyze(args: argparse.Namespace) -> int:
    """``cartpend analyze``: a recorder bag; :func:`cartpend_ros.analysis.bag.analyze_bag`."""
    if not Path(args.bag).exists():
        raise InputError(f'bag {args.bag!r} does not exist')
    return _dispatch(args, 'cartpend_ros.analysis.bag', 'analyze_bag')


def cmd_compare(args: argparse.Namespace) -> int:
    """``cartpend compare``: several runs; :func:`cartpend_ros.analysis.compare.compare_runs`."""
    if len(args.runs) < 2:
        raise InputError(f'compare needs at least two run directories, got {len(args.runs)}')
    return _dispatch(args, 'cartpend_ros.analysis.compare', 'compare_runs')


def cmd_sweep(args: argparse.Namespace) -> int:
    """``cartpend sweep``: a design of experiments; :func:`cartpend_ros.sweep.run_sweep`."""
    return _dispatch(args, 'cartpend_ros.sweep', 'run_sweep')


def cmd_design(args: argparse.Namespace) -> int:
    """``cartpend design``: the LMI (55)-(56) for C, with L B and the poles of A + BC."""
    from cartpend_ros.core.design import design_gain, l_pinv, lb_warning
    from cartpend_ros.core.model import error_system

    exp = load_config(args)
    A, B = error_system(exp.robot)
    L_exp = [float(v) for v in exp.ismc_controller.L]
    L_pinv = l_pinv(B)
    L = L_pinv if args.l_pinv else L_exp
    res = design_gain(A, B, decay=args.decay, gain_bound=args.gain_bound, solver=args.solver,
                      L=L)
    LB_pinv = float(L_pinv @ B)
    warning = lb_warning(res.LB)
    if warning is not None:
        print(f'warning: {warning}', file=sys.stderr)
    if args.json:
        doc = {
            'C': [float(c) for c in res.C],
            'LB': res.LB,
            'poles': [[float(p.real), float(p.imag)] for p in res.poles],
            'decay': res.decay,
            'L': [float(v) for v in res.L],
            'L_pinv': [float(v) for v in L_pinv],
            'LB_pinv': LB_pinv,
            'solver': res.solver,
            'warning': warning,
            'gain_bound': res.gain_bound,
            'margin': res.margin,
            'solve_time': res.solve_time,
        }
        print(json.dumps(doc, indent=2))
        return 0
    print(_design_text(exp, res, L_pinv, LB_pinv, from_pinv=args.l_pinv))
    return 0


def _design_text(exp: Experiment, res: DesignResult, L_pinv: Any, LB_pinv: float, *,
                 from_pinv: bool) -> str:
    import numpy as np

    from cartpend_ros.experiment import format_float

    bound = 'none' if res.gain_bound is None else f'{res.gain_bound:g}'
    source = 'L = B^+' if from_pinv else f'L of {exp.name}'
    lines = [
        f'C      = {_vec(res.C)}',
        f'         ||C|| = {float(np.linalg.norm(res.C)):.4g} (bound {bound}), '
        f'decay {res.decay:g} 1/s, margin {res.margin:.4g} 1/s',
        f'poles  = {_poles(res.poles)}   (of A + BC, 1/s)',
        f'LB     = {res.LB:.6g}   ({source} = {_vec(res.L)})',
        f'L_pinv = {_vec(L_pinv)}   (L = B^+ gives LB = {LB_pinv:.6g})',
        f'solver = {res.solver}, {1e3 * res.solve_time:.1f} ms',
        f"use it: --set 'ismc_controller.C=[{', '.join(format_float(c) for c in res.C)}]'",
    ]
    return '\n'.join(lines)


def _vec(values: Any) -> str:
    return '[' + ', '.join(f'{float(v):.6g}' for v in values) + ']'


def _poles(poles: Any) -> str:
    parts: list[str] = []
    for p in poles:
        if p.imag < 0.0 and any(abs(q - p.conjugate()) < 1e-12 * max(1.0, abs(p)) for q in poles):
            continue  # shown with its conjugate as re ± im j
        if p.imag > 0.0:
            parts.append(f'{p.real:.4g} ± {p.imag:.4g}j')
        else:
            parts.append(f'{p.real:.4g}')
    return ', '.join(parts)


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    'sim': cmd_sim,
    'run': cmd_run,
    'analyze': cmd_analyze,
    'compare': cmd_compare,
    'design': cmd_design,
    'sweep': cmd_sweep,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``cartpend``; returns the exit code (see the module docstring)."""
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(None if argv is None else list(argv))
        except SystemExit as exc:  # --help and --version
            return exc.code if isinstance(exc.code, int) else 0
        except _UsageError as exc:
            print(f"error: {exc} (see '{exc.prog} --help')", file=sys.stderr)
            return 2
        return COMMANDS[args.command](args)
    except _UnavailableError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except InputError as exc:
        print(f'error: {_one_line(exc)}', file=sys.stderr)
        return 2
    except CartpendError as exc:
        print(f'error: {_one_line(exc)}', file=sys.stderr)
        return 1
    except OSError as exc:
        # A file the user named (an --out that cannot be written, ...): bad input, no traceback.
        where = f'{exc.filename}: ' if exc.filename else ''
        print(f'error: {where}{exc.strerror or exc}', file=sys.stderr)
        return 2


def _one_line(exc: BaseException) -> str:
    text = ' '.join(str(exc).split())
    return text or type(exc).__name__


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
