"""The command line: ``python -m hydraulic_arc VERB`` for machines with or without ROS.

Every verb exits 0 on success and 2 with a one-line ``hydraulic_arc: error: ...`` on bad
input. Verbs that need ROS (``demo``) import rclpy only when they run. A verb's module is
imported only when that verb is called (``--help`` of the top level imports none of them); a
verb whose packages of the ``tools`` extra are missing exits 2 with the pip line to run.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time
import warnings
from typing import Callable, Sequence

from hydraulic_arc.core.errors import CliError, HydraulicArcError
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import CONTROLLERS, GAIN_SETS, SCENARIOS


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--scenario', default='sine', help=f"one of {', '.join(SCENARIOS)}")
    p.add_argument('--controller', default='arcv', help=f"one of {', '.join(CONTROLLERS)}")
    p.add_argument('--gains', default='tuned', choices=sorted(GAIN_SETS),
                   help='shipped gain set (config/controller.yaml or '
                        'config/controller_paper_gains.yaml)')
    p.add_argument('--params', type=pathlib.Path, default=None,
                   help="params file whose control.* entries (keyed '/**:') overlay the "
                        'gain set, e.g. config/controller_1ms.yaml')
    p.add_argument('--config-dir', type=pathlib.Path, default=CONFIG_DIR,
                   help='folder with actuator_sim.yaml, controller*.yaml, scenarios.yaml')
    p.add_argument('--duration', type=float, default=None,
                   help="override the scenario's duration (s)")
    p.add_argument('--sample-period', type=float, default=None, metavar='S',
                   help='control sample period T_s (s); with --gains tuned the shipped gains '
                        'for it (config/controller_1ms.yaml, _2ms.yaml) overlay '
                        'controller.yaml')
    p.add_argument('--plant', type=pathlib.Path, default=None,
                   help='plant file in actuator_sim.yaml format (e.g. identify\'s '
                        'identified_plant.yaml) instead of the one in --config-dir')


def _positive(value: float | None, name: str) -> None:
    if value is not None and not value > 0:
        raise CliError(f'{name} must be positive, got {value}')


def _command_delay(args: argparse.Namespace):
    """Return the CommandDelay of --delay-samples/--latency/--jitter, None for none."""
    from hydraulic_arc.core.simulation import CommandDelay

    samples = getattr(args, 'delay_samples', 0)
    latency = getattr(args, 'latency', 0.0)
    jitter = getattr(args, 'jitter', 0.0)
    if samples < 0:
        raise CliError(f'--delay-samples must not be negative, got {samples}')
    for value, name in ((latency, '--latency'), (jitter, '--jitter')):
        if not value >= 0.0 or not math.isfinite(value):
            raise CliError(f'{name} must be a finite value >= 0, got {value}')
    delay = CommandDelay(samples, latency, jitter, getattr(args, 'delay_seed', 0))
    return None if delay.none else delay


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run one closed-loop simulation and print its metrics."""
    from hydraulic_arc.core.metrics import result_metrics
    from hydraulic_arc.core.setup_config import load_setup
    from hydraulic_arc.core.simulation import simulate

    _positive(args.duration, '--duration')
    _positive(args.sample_period, '--sample-period')
    if getattr(args, 'out', None) is not None:
        from hydraulic_arc.bags.rosbag_mcap import check_output
        check_output(args.out)  # fail now, not after the simulation
    setup = load_setup(args.scenario, args.controller, args.gains, args.config_dir,
                       args.params, args.sample_period)
    if getattr(args, 'plant', None) is not None:
        import dataclasses

        from hydraulic_arc.core.setup_config import load_plant_file
        plant, sensor = load_plant_file(args.plant)
        setup = dataclasses.replace(setup, plant=plant, sensor=sensor)
    scenario = setup.scenario
    if args.duration is not None:
        scenario = scenario.replace(duration_s=args.duration)
    delay = _command_delay(args)
    start = time.perf_counter()
    result = simulate(scenario, setup.controller, setup.plant, setup.sensor, args.scenario,
                      delay=delay)
    wall = time.perf_counter() - start
    metrics = result_metrics(result, setup.controller.command_limit_v)
    if getattr(args, 'out', None) is not None:
        from hydraulic_arc.bags.recording import write_simulation_bag
        write_simulation_bag(args.out, result, setup)
    if args.json:
        print(json.dumps(metrics))
    else:
        for key, value in metrics.items():
            print(f'{key:28s} {value}')
        print(f"{'wall_time_s':28s} {wall:.3f}")
    return 0


def cmd_paper(args: argparse.Namespace) -> int:
    """Reproduce Section 4: 18 runs × 2 gain sets, figures and report.md."""
    from hydraulic_arc.tools.paper import run_paper

    if args.robust_runs < 0:
        raise CliError(f'--robust-runs must be non-negative, got {args.robust_runs}')
    summary = run_paper(args.out, args.config_dir, figures=not args.no_figures,
                        robust_runs=args.robust_runs)
    print(f"{summary['runs']} runs in {summary['wall_s']:.1f} s "
          f"(simulation {summary['simulation_s']:.1f} s); report: {args.out / 'report.md'}")
    for gains in ('tuned', 'paper'):
        for row in summary[f'claims_{gains}']:
            verdict = row.get('basis') or ('holds' if row['holds'] else 'FAILS')
            print(f"[{gains:5s}] {verdict}: {row['claim']} "
                  f"— {row['measured']}")
    return 0


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """Return the argument parser with every verb.

    :param verb: the verb whose options are wanted; of the verbs in :data:`EXTRA_VERBS`
        only this one's module is imported, the others are listed with their help alone
        (None: the top level, no verb module imported; ``'*'``: every verb complete).
    """
    parser = argparse.ArgumentParser(prog='python -m hydraulic_arc', description=__doc__)
    verbs = parser.add_subparsers(dest='verb', metavar='VERB', required=True)

    p = verbs.add_parser('simulate', help='run one closed-loop simulation, print metrics',
                         description=cmd_simulate.__doc__)
    _add_run_arguments(p)
    p.add_argument('--json', action='store_true', help='print the metrics as one JSON object')
    p.add_argument('--out', type=pathlib.Path, default=None,
                   help='also write the run to this MCAP file (ros2 profile)')
    p.add_argument('--delay-samples', type=int, default=0, metavar='D',
                   help='each command reaches the valve D whole samples late (a drive that '
                        'writes it at its next cycle: 1; default: %(default)s)')
    p.add_argument('--latency', type=float, default=0.0, metavar='S',
                   help='plus this constant transport latency (s), e.g. the measured DDS '
                        'latency (default: %(default)s)')
    p.add_argument('--jitter', type=float, default=0.0, metavar='S',
                   help='plus an exponential jitter of this mean (s), seeded by '
                        '--delay-seed (default: %(default)s)')
    p.add_argument('--delay-seed', type=int, default=0, metavar='N',
                   help='seed of the jitter (default: %(default)s)')
    p.set_defaults(func=cmd_simulate)

    p = verbs.add_parser('paper', help="reproduce the paper's Section 4 (figures, report)",
                         description=cmd_paper.__doc__)
    p.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out/paper'),
                   help='output folder (default out/paper)')
    p.add_argument('--config-dir', type=pathlib.Path, default=CONFIG_DIR)
    p.add_argument('--no-figures', action='store_true', help='metrics and report only')
    p.add_argument('--robust-runs', type=int, default=200, metavar='N',
                   help='Monte Carlo runs per scenario and variant of the robust-ARC(v) '
                   'study in report.md; 0 skips it (default: %(default)s)')
    p.set_defaults(func=cmd_paper)

    for name, module, add, run, help_text in EXTRA_VERBS:
        if verb in (name, '*'):
            _add_optional_verb(verbs, name, module, add, run, help_text)
        else:
            verbs.add_parser(name, help=help_text, description=help_text)
    return parser


#: Verbs implemented in their own modules: (verb, module, add-arguments function, run
#: function, help). The module is imported only when its verb is called (to build that
#: verb's parser); rclpy is imported by the run function, never at import time.
EXTRA_VERBS = (
    ('demo', 'hydraulic_arc.tools.demo', 'add_demo_arguments', 'run_demo',
     'run the ROS nodes in closed loop on localhost DDS'),
    ('analyze', 'hydraulic_arc.tools.analysis', 'add_arguments', 'run',
     'metrics and plots from recorded bags'),
    ('replay', 'hydraulic_arc.tools.replay', 'add_arguments', 'run',
     'run a controller over the sensor streams of a bag'),
    ('bench', 'hydraulic_arc.tools.bench', 'add_arguments', 'run',
     'measure speed against the targets'),
    ('montecarlo', 'hydraulic_arc.tools.montecarlo', 'add_arguments', 'run',
     'robustness over the uncertainty set'),
    ('identify', 'hydraulic_arc.tools.identify', 'add_arguments', 'run',
     'identify the plant from excitation bags; write plant and controller files'),
    ('tune', 'hydraulic_arc.tools.tune', 'add_arguments', 'run',
     'robust gain search over the uncertainty set around a plant'),
    ('soak', 'hydraulic_arc.tools.soak', 'add_arguments', 'run',
     'the axis in real time for minutes under a seeded fault injector, with checks'),
    ('rigcheck', 'hydraulic_arc.tools.rigcheck', 'add_arguments', 'run',
     'driver, controller and recorder (or the in-process loop, --hardware) at a rig rate: '
     'skipped samples, age, overruns, faults, drops, CPU'),
)


#: The packages of the ``tools`` extra (setup.py): the commissioning and study verbs
#: (paper, montecarlo, identify, tune, bench, analyze --plot) import them when they run.
TOOLS_EXTRA = frozenset({'optuna', 'dask', 'distributed', 'matplotlib', 'scipy'})
TOOLS_INSTALL = "pip install 'hydraulic_arc[tools]'"


def missing_tools_package(exc: BaseException) -> str | None:
    """Return the package of the ``tools`` extra whose absence ``exc`` reports, or None."""
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        top = exc.name.split('.')[0]
        if top in TOOLS_EXTRA:
            return top
    return None


def chosen_verb(argv: Sequence[str]) -> str | None:
    """Return the verb of a command line: its first word that is not an option.

    The top level has no option that takes a value, so that word is the verb.
    """
    return next((word for word in argv if not word.startswith('-')), None)


def _add_optional_verb(verbs, name: str, module: str, add: str, run: str,
                       help_text: str) -> None:
    import importlib

    mod = importlib.import_module(module)
    p = verbs.add_parser(name, help=help_text, description=(mod.__doc__ or '').split('\n')[0])
    getattr(mod, add)(p)
    p.set_defaults(func=getattr(mod, run))


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    # A configuration warning is for the user: one line, no source location.
    print(f'hydraulic_arc: warning: {message}', file=sys.stderr if file is None else file)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    warnings.showwarning = _warning_line
    argv = sys.argv[1:] if argv is None else list(argv)
    verb = chosen_verb(argv)
    try:
        parser = build_parser(verb)
        args = parser.parse_args(argv)
        func: Callable[[argparse.Namespace], int] = args.func
        return func(args)
    except ModuleNotFoundError as exc:
        package = missing_tools_package(exc)
        if package is None:
            raise
        print(f'hydraulic_arc: error: {verb} needs {package}, which is not installed: '
              f'{TOOLS_INSTALL}', file=sys.stderr)
        return 2
    except (HydraulicArcError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        # One error path: every package error (ConfigError, BagError, WireError, CliError,
        # AnalysisError) derives from HydraulicArcError and is one line.
        print(f'hydraulic_arc: error: {_one_line(exc)}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('hydraulic_arc: interrupted', file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return ' '.join(text.split())
