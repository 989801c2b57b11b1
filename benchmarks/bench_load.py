"""
The node under load, as a process, beside a trivial rclpy subscriber in the same run.

Run: ``.venv/bin/python benchmarks/bench_load.py`` (about 6 minutes; ``--quick``: about 2;
``--soak-minutes N``: scenario (a) for N minutes, the node only, RSS every 30 s). LOCALHOST
discovery; without ``$ROS_DOMAIN_ID`` it claims a free id the way ``make bench`` and the tests
do (tools/ros_env.py).

Every scenario runs twice, in turn: against the node (``pose_interp_node --ros-args
--params-file <yaml>``, 10 PoseStamped sources, reliable QoS) and against the anchor, a trivial
rclpy node with one callback per topic that only counts (``tools/load_procs.py anchor``), so that
what the node loses beyond rclpy's own ceiling shows. The publishers and the client are separate
processes (``tools/load_procs.py publish`` / ``client``), stamped with the wall clock.

- (a) 10 sources x 200 Hz + 200 get_pose calls/s (1 stamp, 50 ms behind now, a call at every
  tick whether or not the one before was answered) for 60 s;
- (b) 10 sources x 1 kHz for 20 s (two publisher processes);
- (c) one source, the rate stepped up (1, 2, 4, 8, 16 kHz) until a step loses samples.

Printed per run: samples published; received by the target (``received`` on /diagnostics when it
is there; else held + dropped when the window covers the run; else the sum of ``input_rate_hz``
x the report interval, marked ``~``); held; ``lost`` (n/a where the node has no such key);
dropped (``drops_*``); unaccounted (published - received - lost); CPU % of one core of the
target, the publishers and the client over the publishing time (``/proc/<pid>/stat``); the
target's RSS at start, middle and end; get_pose p50 / p99 during the load; the load average.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time

from _dds import isolate_dds  # noqa: E402  (benchmarks/_dds.py)

# Before rclpy is imported (in main); held for the life of the process.
_DOMAIN_LOCK = isolate_dds()

REPO = Path(__file__).resolve().parents[1]
PROCS = REPO / 'tools' / 'load_procs.py'
NODE_EXE = Path(sys.executable).parent / 'pose_interp_node'
CLK_TCK = os.sysconf('SC_CLK_TCK')
NODE_NAME = 'pose_interp'
ANCHOR_NAME = 'load_anchor'
QOS_DEPTH = 1000
# The node's window in (a) and the soak: its default, so that memory must level off.
DEFAULT_WINDOW_S = 30.0
# Enough for the processes to start and match before publishing begins (a loaded machine).
START_MARGIN_S = 8.0
START_TIMEOUT_S = 60.0
# After the publishers end, the target has this long to take what is still queued.
SETTLE_TIMEOUT_S = 30.0
# Counts unchanged for this long after the publishers ended: the target has drained.
SETTLED_S = 3.0
STEP_RATES_HZ = (1000.0, 2000.0, 4000.0, 8000.0, 16000.0)
# A step whose publisher reached less than this fraction of its rate ends the stepping.
ACHIEVED_FRACTION = 0.9
TARGET_NODE_CPU_PCT = 50.0
SOAK_RSS_EVERY_S = 30.0
MIB = 1024 * 1024


@dataclass(frozen=True)
class Scenario:
    key: str
    label: str
    sources: int
    rate_hz: float
    duration_s: float
    calls_hz: float = 0.0
    window_s: float = DEFAULT_WINDOW_S
    publishers: int = 1
    depth: int = QOS_DEPTH


class Proc:
    """A child process under ``timeout -k 5``, its stdout lines collected by a thread."""

    def __init__(self, label: str, argv: list[str], limit_s: float,
                 env: dict[str, str] | None = None, cwd: Path | None = None) -> None:
        self.label = label
        self.popen = subprocess.Popen(
            ['timeout', '-k', '5', str(int(limit_s)), *argv], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})}, cwd=cwd)
        self.lines: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, args=(self.popen.stdout, self.lines),
                         daemon=True).start()
        threading.Thread(target=self._read, args=(self.popen.stderr, self.err),
                         daemon=True).start()
        self._pid = None

    @staticmethod
    def _read(stream, into) -> None:
        for line in stream:
            into.append(line.rstrip('\n'))

    @property
    def pid(self) -> int | None:
        """The pid of the program itself: the leaf below ``timeout``."""
        if self._pid is None:
            pid = self.popen.pid
            for _ in range(4):
                try:
                    children = Path(f'/proc/{pid}/task/{pid}/children').read_text().split()
                except OSError:
                    return None
                if not children:
                    break
                pid = int(children[0])
            if pid != self.popen.pid:
                self._pid = pid
        return self._pid

    def cpu_s(self) -> float:
        """User + system CPU seconds of the program so far (all threads); NaN once gone."""
        try:
            fields = Path(f'/proc/{self.pid}/stat').read_text().rsplit(')', 1)[1].split()
        except (OSError, TypeError):
            return float('nan')
        return (int(fields[11]) + int(fields[12])) / CLK_TCK

    def threads_cpu_s(self) -> dict[int, tuple[str, float]]:
        """CPU seconds of each thread of the program so far: ``{tid: (name, seconds)}``."""
        out = {}
        try:
            tids = os.listdir(f'/proc/{self.pid}/task')
        except (OSError, TypeError):
            return out
        for tid in tids:
            try:
                comm = Path(f'/proc/{self.pid}/task/{tid}/comm').read_text().strip()
                fields = Path(f'/proc/{self.pid}/task/{tid}/stat').read_text().rsplit(')', 1)[
                    1].split()
            except OSError:
                continue
            out[int(tid)] = (comm, (int(fields[11]) + int(fields[12])) / CLK_TCK)
        return out

    def rss_mib(self) -> float:
        try:
            for line in Path(f'/proc/{self.pid}/status').read_text().splitlines():
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) * 1024 / MIB
        except (OSError, TypeError):
            pass
        return float('nan')

    def result(self) -> dict:
        """The JSON line the role printed at its end ({} when there is none)."""
        for line in reversed(self.lines):
            if line.startswith('{'):
                return json.loads(line)
        return {}

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT to the program, then wait; kill the whole chain after ``timeout_s``."""
        if self.popen.poll() is None and self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        code = self.wait(timeout_s)
        if code is None:
            self.popen.kill()
            code = self.popen.wait()
        return code


class Monitor:
    """Reads /diagnostics in this process: every report, by the prefix of its status names."""

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        rclpy.init()
        self.node = rclpy.create_node('bench_load_monitor')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.reports: list[tuple[str, int, dict[str, dict[str, str]]]] = []
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self._take,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def _take(self, msg) -> None:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        by_prefix: dict[str, dict[str, dict[str, str]]] = {}
        for status in msg.status:
            prefix, _, what = status.name.partition(': source ')
            if what:
                by_prefix.setdefault(prefix, {})[what] = {kv.key: kv.value for kv in status.values}
        for prefix, sources in by_prefix.items():
            self.reports.append((prefix, stamp_ns, sources))

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, wall_time: float) -> None:
        self.spin_for(max(0.0, wall_time - time.time()))

    def last_index(self, prefix: str) -> int:
        """Index in ``reports`` of the newest report of ``prefix`` (0 when there is none)."""
        for k in range(len(self.reports) - 1, -1, -1):
            if self.reports[k][0] == prefix:
                return k
        return 0

    def of(self, prefix: str, since: int = 0) -> list[tuple[int, dict[str, dict[str, str]]]]:
        return [(t, s) for p, t, s in self.reports[since:] if p == prefix]

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


def _sum_key(sources: dict[str, dict[str, str]], key: str) -> int | None:
    """Sum of an integer key over the sources; None where no source has it."""
    values = [int(v[key]) for v in sources.values() if key in v]
    return sum(values) if values else None


def _drops(sources: dict[str, dict[str, str]]) -> int | None:
    values = [int(v) for s in sources.values() for k, v in s.items() if k.startswith('drops_')]
    return sum(values) if values else None


def _rate_integral(reports) -> float:
    """Samples received, from ``input_rate_hz`` x the interval since the report before."""
    total = 0.0
    for (t0, _), (t1, sources) in zip(reports, reports[1:]):
        total += sum(float(v.get('input_rate_hz', 'nan')) for v in sources.values()) * (
            (t1 - t0) * 1e-9)
    return total


def tally(reports, published: int, covers_run: bool) -> dict:
    """The counts of the last report: received (and how it was known), held, lost, dropped."""
    if not reports:
        return {'received': None, 'how': 'no report', 'held': None, 'lost': None,
                'dropped': None, 'unaccounted': None, 'estimate': None}
    last = reports[-1][1]
    held = _sum_key(last, 'samples_held')
    dropped = _drops(last)
    lost = _sum_key(last, 'lost')
    received = _sum_key(last, 'received')
    estimate = _rate_integral(reports) if all('input_rate_hz' in s
                                              for _, r in reports for s in r.values()) else None
    how = 'received'
    if received is None and covers_run and held is not None:
        # Samples a time policy keeps back (``held_back``, where there is one) were received too.
        received = held + (dropped or 0) + (_sum_key(last, 'held_back') or 0)
        how = 'held+dropped'
    elif received is None and estimate is not None:
        received, how = round(estimate), '~rate'
    unaccounted = None if received is None else published - received - (lost or 0)
    return {'received': received, 'how': how, 'held': held, 'lost': lost, 'dropped': dropped,
            'unaccounted': unaccounted, 'estimate': estimate}


def _node_yaml(path: Path, topics: list[str], window_s: float, depth: int) -> None:
    names = [f's{i}' for i in range(len(topics))]
    lines = [f'{NODE_NAME}:', '  ros__parameters:', f'    sources: [{", ".join(names)}]',
             '    outputs: []', '    triggers: []', '    diagnostics_rate_hz: 1.0']
    for name, topic in zip(names, topics):
        lines += [f'    {name}:', f'      topic: {topic}', '      type: PoseStamped',
                  f'      window_s: {window_s:.1f}', '      qos: reliable',
                  f'      qos_depth: {depth}']
    path.write_text('\n'.join(lines) + '\n')


def _cpu_pct(procs: list[Proc], before: list[float], after: list[float], wall_s: float) -> float:
    del procs
    return 100.0 * sum(b - a for a, b in zip(before, after)) / wall_s


def _top_threads(before, after, wall_s: float, top: int = 3) -> list[tuple[str, float]]:
    """The busiest threads of the target over the load: ``[(name, % of a core)]``."""
    shares = [(name, 100.0 * (cpu - before.get(tid, (name, 0.0))[1]) / wall_s)
              for tid, (name, cpu) in after.items()]
    return sorted(shares, key=lambda x: -x[1])[:top]


def run(scn: Scenario, target: str, monitor: Monitor, work: Path, run_id: int,
        rss_every_s: float = 0.0, baseline: Path | None = None) -> dict:
    """
    One scenario against ``target``; returns its figures.

    ``target``: 'node', 'anchor', or 'baseline' (the node of the checkout at ``baseline``, run
    with ``python -m pose_interp.ros.node`` and that checkout first on ``PYTHONPATH``, for a
    before / after in one run).
    """
    py = sys.executable
    topics = [f'/load/r{run_id}/s{i}' for i in range(scn.sources)]
    limit_s = scn.duration_s + START_MARGIN_S + START_TIMEOUT_S + 2 * SETTLE_TIMEOUT_S
    if target == 'node':
        params = work / f'run{run_id}.yaml'
        _node_yaml(params, topics, scn.window_s, scn.depth)
        prefix = NODE_NAME
        tgt = Proc('node', [str(NODE_EXE), '--ros-args', '--params-file', str(params)], limit_s)
    elif target == 'baseline':
        params = work / f'run{run_id}.yaml'
        _node_yaml(params, topics, scn.window_s, scn.depth)
        prefix = NODE_NAME
        tgt = Proc('baseline', [py, '-m', 'pose_interp.ros.node', '--ros-args', '--params-file',
                                str(params)], limit_s, cwd=baseline,  # -m: cwd is on sys.path
                   env={'PYTHONPATH': os.pathsep.join(
                       [str(baseline), os.environ.get('PYTHONPATH', '')]).rstrip(os.pathsep)})
    else:
        prefix = ANCHOR_NAME
        tgt = Proc('anchor', [py, str(PROCS), 'anchor', '--name', ANCHOR_NAME, '--topics',
                              ','.join(topics), '--depth', str(scn.depth),
                              '--max-s', str(limit_s)], limit_s)
    others: list[Proc] = []
    try:
        since = len(monitor.reports)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not monitor.of(prefix, since):
            if time.monotonic() > deadline or tgt.popen.poll() is not None:
                raise RuntimeError(f'{target} gave no /diagnostics within {START_TIMEOUT_S} s: '
                                   + ' | '.join(tgt.err[-5:]))
            monitor.spin_for(0.1)
        rss_start = tgt.rss_mib()
        start_at = time.time() + START_MARGIN_S
        groups = [topics[k::scn.publishers] for k in range(scn.publishers)]
        pubs = [Proc(f'pub{k}', [py, str(PROCS), 'publish', '--name', f'load_pub{k}',
                                 '--topics', ','.join(g), '--rate', str(scn.rate_hz),
                                 '--duration', str(scn.duration_s), '--depth', str(scn.depth),
                                 '--start-at', f'{start_at:.3f}', '--max-s', str(limit_s)],
                     limit_s) for k, g in enumerate(groups)]
        others += pubs
        clients = []
        if scn.calls_hz > 0:
            clients.append(Proc('client', [
                py, str(PROCS), 'client', '--name', 'load_client', '--service',
                f'/{prefix}/get_pose', '--sources', ','.join(f's{i}' for i in range(scn.sources)),
                '--rate', str(scn.calls_hz), '--duration', str(scn.duration_s),
                '--start-at', f'{start_at:.3f}', '--max-s', str(limit_s)], limit_s))
            others += clients
        monitor.spin_until(start_at)
        # The last report before the publishing starts is the baseline of the rate sum.
        first = monitor.last_index(prefix)
        load_start = os.getloadavg()[0]
        watched = [tgt, *pubs, *clients]
        cpu0 = [p.cpu_s() for p in watched]
        threads0 = tgt.threads_cpu_s()
        rss_series = []
        mid_at = start_at + scn.duration_s / 2
        rss_mid = float('nan')
        t = start_at
        while t < start_at + scn.duration_s:
            step_end = min(start_at + scn.duration_s, t + (rss_every_s or scn.duration_s))
            if t < mid_at <= step_end:
                monitor.spin_until(mid_at)
                rss_mid = tgt.rss_mib()
            monitor.spin_until(step_end)
            t = step_end
            if rss_every_s:
                rss_series.append((t - start_at, tgt.rss_mib()))
        cpu1 = [p.cpu_s() for p in watched]
        threads1 = tgt.threads_cpu_s()
        load_end = os.getloadavg()[0]
        wall_s = scn.duration_s
        # The publishers end after their samples are acked (or ACK_WAIT_S).
        for p in pubs:
            while p.popen.poll() is None and time.time() < start_at + limit_s:
                monitor.spin_for(0.2)
        published = sum(sum(p.result().get('published', {}).values()) for p in pubs)
        achieved = min((p.result().get('achieved_hz', 0.0) for p in pubs), default=0.0)
        # Drain: counts unchanged for SETTLED_S, or everything accounted for.
        settle_end = time.monotonic() + SETTLE_TIMEOUT_S
        last_counts, last_change = None, time.monotonic()
        drained_at = time.time()
        while time.monotonic() < settle_end:
            monitor.spin_for(0.5)
            reports = monitor.of(prefix, first)
            fig = tally(reports, published, scn.duration_s + 5.0 < scn.window_s)
            counts = (fig['received'], fig['held'], fig['lost'], fig['dropped'])
            if counts != last_counts:
                last_counts, last_change = counts, time.monotonic()
                drained_at = time.time()
            if fig['unaccounted'] == 0 or time.monotonic() - last_change > SETTLED_S:
                break
        rss_end = tgt.rss_mib()
        for c in clients:
            c.wait(scn.duration_s + SETTLE_TIMEOUT_S)
        reports = monitor.of(prefix, first)
        fig = tally(reports, published, scn.duration_s + 5.0 < scn.window_s)
        fig.update({
            'scenario': scn.key, 'target': target, 'published': published,
            'achieved_hz': achieved, 'rss': (rss_start, rss_mid, rss_end),
            'rss_series': rss_series,
            'threads': _top_threads(threads0, threads1, scn.duration_s),
            'cpu_target': _cpu_pct([tgt], cpu0[:1], cpu1[:1], wall_s),
            'cpu_pubs': _cpu_pct(pubs, cpu0[1:1 + len(pubs)], cpu1[1:1 + len(pubs)], wall_s),
            'cpu_client': (_cpu_pct(clients, cpu0[1 + len(pubs):], cpu1[1 + len(pubs):], wall_s)
                           if clients else None),
            'client': clients[0].result() if clients else None,
            'drain_s': max(0.0, drained_at - (start_at + scn.duration_s)),
            'load': (load_start, load_end),
            'acked': all(p.result().get('acked', False) for p in pubs),
        })
        return fig
    finally:
        for p in others:
            p.stop()
        code = tgt.stop()
        if code not in (0, -signal.SIGINT, 130) and target != 'anchor':
            print(f'  (the node exited with {code}: {" | ".join(tgt.err[-3:])})')


def _n(x, fmt='{:d}') -> str:
    return 'n/a' if x is None else fmt.format(x)


def _statuses(counts: dict[str, int]) -> str:
    from pose_interp.core.status import status_name
    return ', '.join(f'{status_name(int(k))} {v}' for k, v in sorted(counts.items()))


def print_run(fig: dict) -> None:
    rec = _n(fig['received'])
    if fig['how'] == '~rate':
        rec = '~' + rec
    rss = fig['rss']
    c = fig['client']
    calls = ''
    if c:
        calls = (f'; get_pose p50 {c.get("p50_ms", float("nan")):.2f} ms p99 '
                 f'{c.get("p99_ms", float("nan")):.2f} ms ({c.get("calls", 0)} calls, '
                 f'{c.get("answered", 0)} answered, '
                 f'{c.get("timeouts", 0)} timeouts; statuses {_statuses(c.get("statuses", {}))})')
    est = fig['estimate']
    print(f'  {fig["target"]:6s} published {fig["published"]:7d} (at {fig["achieved_hz"]:.0f} Hz'
          f' a source{"" if fig["acked"] else ", NOT all acked"})  received {rec:>8s} '
          f'[{fig["how"]}]  held {_n(fig["held"])}  lost {_n(fig["lost"])}  dropped '
          f'{_n(fig["dropped"])}  unaccounted {_n(fig["unaccounted"])}'
          + (f'  (rate sum {est:.0f})' if est is not None and fig['how'] != '~rate' else ''))
    print(f'         CPU % of a core: target {fig["cpu_target"]:.0f}, publishers '
          f'{fig["cpu_pubs"]:.0f}' + (f', client {fig["cpu_client"]:.0f}'
                                      if fig['cpu_client'] is not None else '')
          + ' (threads: ' + ', '.join(f'{n} {c:.0f}' for n, c in fig['threads']) + ')'
          + f'; RSS MiB start {rss[0]:.0f} mid {rss[1]:.0f} end {rss[2]:.0f}; drained '
          f'{fig["drain_s"]:.1f} s after the end; load {fig["load"][0]:.2f} -> '
          f'{fig["load"][1]:.2f}' + calls)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='short runs (about 2 minutes)')
    parser.add_argument('--soak-minutes', type=float, default=0.0,
                        help='run scenario (a) this long against the node only')
    parser.add_argument('--only', default='abc', help='scenarios to run (default abc)')
    parser.add_argument('--qos-depth', type=int, default=QOS_DEPTH,
                        help=f'keep-last depth of every publisher and subscription '
                             f'(default {QOS_DEPTH})')
    parser.add_argument('--no-anchor', action='store_true', help='skip the anchor runs')
    parser.add_argument('--baseline', type=Path, default=None,
                        help='a checkout of another commit (git worktree or git archive): its '
                             'node runs too, first, for a before / after in one run')
    args = parser.parse_args()
    if not NODE_EXE.exists():
        print(f'error: {NODE_EXE} not installed (run make setup)', file=sys.stderr)
        return 2
    d_a, d_b, d_c = (15.0, 8.0, 3.0) if args.quick else (60.0, 20.0, 5.0)
    work = Path(tempfile.mkdtemp(prefix='bench_load_'))
    monitor = Monitor()
    run_id = 0
    nodes = ('node',)
    targets = nodes if args.no_anchor else (*nodes, 'anchor')
    if args.baseline is not None:
        if not (args.baseline / 'pose_interp' / 'ros' / 'node.py').is_file():
            print(f'error: --baseline {str(args.baseline)!r}: no pose_interp/ros/node.py there',
                  file=sys.stderr)
            return 2
        targets = ('baseline', *targets)
    print(f'pose_interp load benchmark ({"quick" if args.quick else "full"}; reliable QoS, '
          f'depth {args.qos_depth}, LOCALHOST; {os.cpu_count()} cores; load average '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())} at the start)', flush=True)
    try:
        if args.soak_minutes > 0:
            scn = Scenario('soak', f'soak: 10 x 200 Hz + 200 get_pose/s for '
                           f'{args.soak_minutes:g} min', 10, 200.0, 60.0 * args.soak_minutes,
                           calls_hz=200.0, depth=args.qos_depth)
            print(scn.label, flush=True)
            fig = run(scn, 'node', monitor, work, run_id, rss_every_s=SOAK_RSS_EVERY_S)
            print_run(fig)
            print('  RSS MiB every 30 s: ' + ', '.join(f'{m:.0f}' for _, m in
                                                       fig['rss_series']))
            return 0
        results = {}
        scenarios = []
        if 'a' in args.only:
            scenarios.append(Scenario('a', f'(a) 10 x 200 Hz + 200 get_pose/s, {d_a:g} s, '
                                      f'window {DEFAULT_WINDOW_S:g} s', 10, 200.0, d_a,
                                      calls_hz=200.0, depth=args.qos_depth))
        if 'b' in args.only:
            scenarios.append(Scenario('b', f'(b) 10 x 1 kHz, {d_b:g} s, two publishers', 10,
                                      1000.0, d_b, publishers=2, depth=args.qos_depth))
        for scn in scenarios:
            print(scn.label, flush=True)
            for target in targets:
                run_id += 1
                results[(scn.key, target)] = fig = run(scn, target, monitor, work, run_id,
                                                       baseline=args.baseline)
                print_run(fig)
                sys.stdout.flush()
        if 'c' in args.only:
            print(f'(c) one source, the rate stepped up, {d_c:g} s a step', flush=True)
            for target in targets:
                held_hz = None
                for rate in STEP_RATES_HZ:
                    run_id += 1
                    scn = Scenario(f'c{rate:.0f}', '', 1, rate, d_c, window_s=60.0,
                                   depth=args.qos_depth)
                    fig = run(scn, target, monitor, work, run_id, baseline=args.baseline)
                    print(f'  {rate / 1000:g} kHz:', end='')
                    print_run(fig)
                    sys.stdout.flush()
                    clean = fig['unaccounted'] == 0 and not fig['lost'] and not fig['dropped']
                    if not clean or fig['achieved_hz'] < ACHIEVED_FRACTION * rate:
                        if clean:
                            held_hz = rate
                        why = ('the publisher reached only '
                               f'{fig["achieved_hz"]:.0f} Hz' if clean else 'samples missing')
                        print(f'  {target}: stepping stops at {rate / 1000:g} kHz ({why})')
                        break
                    held_hz = rate
                results[('c', target)] = held_hz
                print(f'  {target}: highest rate held without loss: '
                      f'{_n(held_hz, "{:.0f} Hz")}', flush=True)
        a = results.get(('a', nodes[0]))
        if a is not None:
            cpu_met = a['cpu_target'] < TARGET_NODE_CPU_PCT
            lost_met = a['unaccounted'] == 0 and not a['lost']
            print(f'targets (issue 11) under (a): node CPU < {TARGET_NODE_CPU_PCT:.0f} % of a '
                  f'core: {"met" if cpu_met else "NOT met"} ({a["cpu_target"]:.0f} %); 0 samples '
                  f'lost: {"met" if lost_met else "NOT met"} (unaccounted '
                  f'{_n(a["unaccounted"])}, lost {_n(a["lost"])}, received known by '
                  f'{a["how"]})')
        print(f'load average at the end: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    finally:
        monitor.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
