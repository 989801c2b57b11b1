"""
Many inputs in one run of ``interpolate``, ``evaluate`` or ``info``: in-process or on Dask.

The work unit is one input read, interpolated and written by the command's own single-input
``run`` (the same code as a one-input run), so a batch gives the same bytes as running the
inputs one by one. With ``--jobs 1`` (the default) the units run here, one after the other, and
Dask is not imported. With ``--jobs N`` they run on a ``distributed.LocalCluster`` of N worker
processes on loopback; with ``--scheduler ADDRESS`` (or ``DASK_SCHEDULER_ADDRESS``) on an
existing cluster, whose workers must see the input and output paths (shared storage).

Every input is reported: its stdout and stderr are captured and printed in input order, then a
summary table. The exit status is the worst of the inputs' (an input with unserved stamps is
``EXIT_PARTIAL`` unless ``--allow-partial``); ``EXIT_INTERNAL`` when an input hit a bug.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import io
import json
import logging
import os
from pathlib import Path
import shlex
import shutil
import signal
import sys
import threading
import time
import traceback

from pose_interp.cli import common
from pose_interp.cli.progress import Progress
from pose_interp.core.errors import PoseInterpError
from pose_interp.io.errors import InputFileError, OutputExistsError
from pose_interp.io.inputs import expand_inputs, plan_outputs, same_path

# An input that failed on a bug (an exception that is not a known error): sysexits' EX_SOFTWARE.
EXIT_INTERNAL = 70
SCHEDULER_ENV = 'DASK_SCHEDULER_ADDRESS'
# How long to wait for an existing scheduler to answer before giving up with one line.
CONNECT_TIMEOUT_S = 10.0
# Options that only mean something for one kind of input; in a batch of both kinds each applies
# to the inputs it fits.
BAG_ONLY = ('topic', 'parent', 'child')
FILE_ONLY = ('format', 'times')


class SchedulerError(PoseInterpError, RuntimeError):
    """The Dask scheduler cannot be reached, or the cluster cannot be started."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--jobs`` and ``--scheduler``."""
    group = parser.add_argument_group('many inputs')
    group.add_argument('--jobs', type=int, default=1, metavar='N',
                       help='run the inputs on a local Dask cluster of N worker processes '
                            '(default 1: one after the other, in this process)')
    group.add_argument('--scheduler', metavar='ADDRESS',
                       help=f'run the inputs on an existing Dask cluster (default: '
                            f'${SCHEDULER_ENV}); its workers must see the paths')


@dataclasses.dataclass
class UnitResult:
    """What one input gave: exit code, status word, counts, captured text, seconds."""

    input: str
    output: str = ''
    code: int = common.EXIT_OK
    status: str = 'ok'
    written: int | None = None
    asked: int | None = None
    seconds: float = 0.0
    stdout: str = ''
    stderr: str = ''
    error: str = ''


class _ThreadStream:
    """
    ``sys.stdout``/``sys.stderr`` stand-in that sends each thread's writes where it was told.

    A Dask worker may run several units in threads of one process; swapping ``sys.stdout`` per
    unit would mix their text, so each thread gets a buffer of its own.
    """

    def __init__(self, default) -> None:
        self._default = default
        self._local = threading.local()

    def target(self):
        return getattr(self._local, 'stream', None) or self._default

    def set(self, stream) -> None:
        self._local.stream = stream

    def write(self, text: str) -> int:
        return self.target().write(text)

    def flush(self) -> None:
        self.target().flush()

    def isatty(self) -> bool:
        return False if getattr(self._local, 'stream', None) else self._default.isatty()

    def __getattr__(self, name):
        return getattr(self.target(), name)


_INSTALL_LOCK = threading.Lock()


@contextlib.contextmanager
def _captured():
    """Capture this thread's stdout and stderr into two StringIO (yielded)."""
    with _INSTALL_LOCK:
        for name in ('stdout', 'stderr'):
            if not isinstance(getattr(sys, name), _ThreadStream):
                setattr(sys, name, _ThreadStream(getattr(sys, name)))
    out, err = io.StringIO(), io.StringIO()
    sys.stdout.set(out)
    sys.stderr.set(err)
    try:
        yield out, err
    finally:
        sys.stdout.set(None)
        sys.stderr.set(None)


def run_unit(args: argparse.Namespace) -> UnitResult:
    """
    Run one input with its command's single-input ``run`` and report it; never raises.

    Module-level so that Dask ships it by reference; the namespace carries ``run`` (a module
    function, pickled by reference too).
    """
    result = UnitResult(input=str(args.input), output=str(getattr(args, 'output', '') or ''))
    start = time.perf_counter()
    with _captured() as (out, err):
        try:
            result.code = args.run(args)
        except (PoseInterpError, OSError) as exc:
            result.code = common.EXIT_BAD_INPUT
            result.error = common.one_line(exc)
        except Exception as exc:  # a bug: reported with its traceback, the other inputs go on
            result.code = EXIT_INTERNAL
            result.error = f'internal error: {type(exc).__name__}: {common.one_line(exc)}'
            traceback.print_exc(file=err)
    result.seconds = time.perf_counter() - start
    result.stdout, result.stderr = out.getvalue(), err.getvalue()
    served = getattr(args, 'served', None)
    if served is not None:
        result.written, result.asked = served
    if result.error:
        result.status = 'failed'
    elif result.asked is not None and result.written != result.asked:
        result.status = 'partial'
    elif result.code != common.EXIT_OK:
        result.status = f'exit {result.code}'
    return result


def _unit_args(args: argparse.Namespace, path: Path, absolute: bool) -> argparse.Namespace:
    from pose_interp.io.bags import is_bag_path

    unit = copy.copy(args)
    unit.input = str(path.absolute() if absolute else path)
    unit.in_batch = True
    for name in FILE_ONLY if is_bag_path(path) else BAG_ONLY:
        if hasattr(unit, name):
            setattr(unit, name, None)
    if absolute:
        for name in ('output', 'status_out', 'plot', 'at', 'times', 'config'):
            value = getattr(unit, name, None)
            if value:
                setattr(unit, name, str(Path(value).absolute()))
    return unit


def _plan(args: argparse.Namespace, paths: list[Path]) -> tuple[list[dict], list[Path]]:
    """
    Per input, the options that differ from the shared ones (outputs), checked up front.

    Also the output folders it made (a batch that writes nothing removes them again).
    """
    plans: list[dict] = [{} for _ in paths]
    if args.command == 'interpolate':
        if getattr(args, 'covariance_out', None):
            raise InputFileError(f'--covariance-out {args.covariance_out}: one file for '
                                 f'{len(paths)} inputs; with several inputs each covariance '
                                 'CSV goes beside its output (<name>.cov.csv)')
        out_dir = Path(args.output)
        suffix = '.mcap' if args.output_format == 'bag' else '.txt'
        for plan, out in zip(plans, plan_outputs(paths, out_dir, suffix, force=args.force)):
            plan['output'] = str(out)
        folders = [out_dir]
        if args.status_out:
            status_dir = Path(args.status_out)
            for plan, out in zip(plans, plan_outputs(paths, status_dir, '.status.txt',
                                                     force=args.force)):
                plan['status_out'] = str(out)
            folders.append(status_dir)
    elif args.command == 'evaluate' and args.plot:
        folders = [Path(args.plot)]
        suffix = Path(args.plot).suffix if Path(args.plot).suffix in ('.svg', '.pdf') else ''
        for plan, out in zip(plans, plan_outputs(paths, folders[0], suffix or '.png',
                                                 force=args.force)):
            plan['plot'] = str(out)
    else:
        folders = []
    outputs = [Path(v) for plan in plans for v in plan.values()]
    for i, out in enumerate(outputs):
        for other in outputs[i + 1:]:
            if same_path(out, other):
                raise OutputExistsError(f'{out}: two outputs of this batch would be one file; '
                                        f'give -o and --status-out different folders')
    made = []
    for folder in folders:
        # every missing level, deepest last: removed deepest first when nothing was written
        missing = [f for f in (folder, *folder.parents) if not f.exists()][::-1]
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputFileError(f'{folder}: cannot create the output folder: {err}') from err
        made += missing
    return plans, made


def _remove_empty(folders: list[Path]) -> None:
    """Remove the folders this run made that are still empty (deepest first)."""
    for folder in reversed(folders):
        with contextlib.suppress(OSError):  # not empty, or gone: left as it is
            folder.rmdir()


def dispatch(args: argparse.Namespace) -> int:
    """Run the command on one input as before, or on many as a batch."""
    items = args.input if isinstance(args.input, list) else [args.input]
    if args.jobs < 1:
        raise InputFileError(f'--jobs must be at least 1, got {args.jobs}')
    inputs = expand_inputs(items)
    if not inputs.batch:
        args.input = str(items[0])
        return args.run(args)
    paths = list(inputs.paths)
    plans, made = _plan(args, paths)
    try:
        return _dispatch_batch(args, paths, plans)
    finally:
        _remove_empty(made)


def _dispatch_batch(args: argparse.Namespace, paths: list[Path], plans: list[dict]) -> int:
    """The batch itself: one unit per input, run here or on Dask; the worst exit status."""
    scheduler = args.scheduler or os.environ.get(SCHEDULER_ENV) or None
    remote = scheduler is not None or args.jobs > 1
    units = []
    for path, plan in zip(paths, plans):
        unit = _unit_args(args, path, absolute=remote)
        for key, value in plan.items():
            setattr(unit, key, str(Path(value).absolute()) if remote else value)
        units.append(unit)
    start = time.perf_counter()
    results = _execute(units, args, scheduler)
    elapsed = time.perf_counter() - start
    _print_json(args, results)
    _summary(results, elapsed, scheduler or (f'{args.jobs} local workers' if remote else None))
    return max(r.code for r in results)


def _execute(units: list, args: argparse.Namespace, scheduler: str | None) -> list[UnitResult]:
    progress = Progress(len(units), args.command, args=args, unit='input', min_items=1)
    results: list[UnitResult | None] = [None] * len(units)
    shown = 0
    as_json = getattr(args, 'json', False)
    stdout, stderr = sys.stdout, sys.stderr

    def done(index: int, result: UnitResult) -> None:
        nonlocal shown
        results[index] = result
        progress.update(sum(r is not None for r in results))
        # Text in input order: a unit's lines wait for the units before it.
        while shown < len(results) and results[shown] is not None:
            r = results[shown]
            if r.stdout and not as_json:
                progress.write(r.stdout, stdout)
            text = r.stderr + (f'{common.PROG}: error: {r.error}\n' if r.error else '')
            progress.write(text, stderr)
            shown += 1

    try:
        if scheduler is None and args.jobs == 1:
            for index, unit in enumerate(units):
                done(index, run_unit(unit))
        else:
            _run_dask(units, args.jobs, scheduler, done)
    finally:
        progress.close()
    return results


# The worker processes' interpreter, started with SIGINT ignored (see _workers_ignore_ctrl_c).
_IGNORE_SIGINT_SH = '#!/bin/sh\ntrap \'\' INT\nexec {python} "$@"\n'


@contextlib.contextmanager
def _workers_ignore_ctrl_c():
    """
    Start the worker processes with SIGINT ignored; this process keeps its own Ctrl-C.

    Ctrl-C reaches the terminal's whole process group: a worker still importing printed its own
    KeyboardInterrupt traceback (30 to 100 lines before "interrupted"). A signal ignored at exec
    stays ignored, and Python then installs no handler of its own; the spawn start method clears
    a blocked mask, and ignoring it here would lose this process's Ctrl-C while the cluster
    starts. So the workers' interpreter is a two-line shell script (``trap '' INT``, then exec
    this Python) in a temporary folder, for the time the cluster starts. This process stops the
    workers when it ends (the cluster's context).
    """
    import multiprocessing.spawn
    import tempfile

    folder = tempfile.mkdtemp(prefix='pose_interp_workers_')
    script = Path(folder) / 'python'
    try:
        script.write_text(_IGNORE_SIGINT_SH.format(python=shlex.quote(sys.executable)))
        script.chmod(0o700)
        previous = multiprocessing.spawn.get_executable()
        multiprocessing.spawn.set_executable(str(script))
        try:
            with _ctrl_c_deferred():
                yield
        finally:
            multiprocessing.spawn.set_executable(previous)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def _ctrl_c_deferred():
    """
    A Ctrl-C in the block is raised (KeyboardInterrupt) when it ends, not in the middle.

    Interrupted while its workers start, a LocalCluster cannot close cleanly: distributed
    printed an AssertionError traceback (a worker still in ``Status.init``). Deferred, the
    cluster is up and closes without a word; the wait is the cluster's start (a few seconds).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pressed = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    try:
        yield
    except Exception:
        if pressed:
            # a worker hit in its first instants (its shell not yet ignoring SIGINT) fails
            # the start: the user's Ctrl-C is the news, not the cluster's error
            raise KeyboardInterrupt from None
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    if pressed:
        raise KeyboardInterrupt


def _run_dask(units: list, jobs: int, scheduler: str | None, done) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as err:
        raise SchedulerError(f'--jobs/--scheduler need dask and distributed ({err})') from err

    with contextlib.ExitStack() as stack:
        try:
            if scheduler is not None:
                client = stack.enter_context(Client(scheduler, timeout=CONNECT_TIMEOUT_S))
            else:
                with _workers_ignore_ctrl_c():
                    cluster = stack.enter_context(LocalCluster(
                        n_workers=jobs, threads_per_worker=1, processes=True, host='127.0.0.1',
                        dashboard_address=None, silence_logs=logging.ERROR))
                client = stack.enter_context(Client(cluster))
        except (OSError, TimeoutError) as err:
            where = scheduler or f'a local cluster of {jobs} workers'
            raise SchedulerError(f'cannot reach the Dask scheduler at {where}: '
                                 f'{" ".join(str(err).split())}') from err
        futures = {client.submit(run_unit, unit, pure=False): index
                   for index, unit in enumerate(units)}
        for future in as_completed(futures):
            index = futures[future]
            try:
                result = future.result()
            except Exception as err:  # the worker died or the task could not be sent
                result = UnitResult(input=units[index].input, code=EXIT_INTERNAL,
                                    status='failed',
                                    error=f'worker failed: {type(err).__name__}: {err}')
            done(index, result)


def _print_json(args: argparse.Namespace, results: list[UnitResult]) -> None:
    """``--json`` with several inputs: one list of the inputs' objects (null for a failure)."""
    if not getattr(args, 'json', False):
        return
    items = []
    for r in results:
        try:
            items.append(json.loads(r.stdout) if r.stdout.strip() else None)
        except json.JSONDecodeError:
            items.append(None)
    print(common.json_text(items))


def _summary(results: list[UnitResult], elapsed_s: float, where: str | None) -> None:
    width = max([len(Path(r.input).name) for r in results] + [5])
    lines = [f'{"input":<{width}}  {"status":<8}  {"poses":>9}  {"seconds":>8}  detail']
    for r in results:
        poses = '-' if r.written is None else str(r.written)
        detail = r.error or (f'{r.written} of {r.asked} stamps served'
                             if r.status == 'partial' else '')
        lines.append(f'{Path(r.input).name:<{width}}  {r.status:<8}  {poses:>9}  '
                     f'{r.seconds:>8.2f}  {detail}'.rstrip())
    counts = {s: 0 for s in ('ok', 'partial', 'failed')}
    for r in results:
        counts[r.status] = counts.get(r.status, 0) + 1
    counts = {s: n for s, n in counts.items() if n}
    total = sum(r.written or 0 for r in results)
    tail = f' on {where}' if where else ''
    lines.append(f'{len(results)} inputs: ' + ', '.join(f'{n} {s}' for s, n in counts.items())
                 + f'; {total} poses written in {elapsed_s:.2f} s{tail}')
    print('\n'.join(lines), file=sys.stderr, flush=True)
