"""The whole stack on the fake robot: fake_mcu + driver + IMU filter + controller, each the
installed executable at its defaults (no params file), in real time.

One stack per strategy: the fake MCU is started with the bike held at 3°, the loop runs
``RUN_S`` after the release, the MCU is killed (SIGKILL, its device node removed), and a
new one held at 2° is started on the same link; the driver reconnects and the loop
resumes, no node restarted. What is judged, on the fake MCU's record of the true state
(its CSV, on its own clock): the bike is let go after the filter's calibration, stays up
and settles; when the MCU dies the controller's command is 0 V within 250 ms, read from
message stamps (the stale tick's report against the last sample). How close the criteria
come to the simulated plant's is judged where it is deterministic, in virtual time
(test_fake_mcu_core.py, rwbike_bringup.hardware_loop): in real time the host's load moves
the figures, so the realtime comparison (rwbike_bringup.hardware_realtime, many runs of
both stacks) is measured and documented in docs/hardware.md; the last tests here check
that it measures what it says, not its figures.

The outcome is judged first. A run that balanced is evidence whatever the host did. A
run that did not balance fails the test, unless the host stalled the loop: a gap of more
than ``MAX_STALL_S`` (30 ms from 3°, 50 ms from 2°) between two motor commands in the MCU's
record, or stale input reported by the controller while the bike was free (seen here at a
load average of 12 on 2 cores: commands up to a second apart, and the bike down; from 3°,
at 97 % of what ±12 V can catch, a run with commands 47 ms apart fell too), or ticks the
controller computed from samples older than its stale timeout by their stamps (its
``stale_ticks``: with two test suites at once on 2 cores, the samples queued up half a
second behind real time and the bike fell with commands at most 29 ms apart). Such a run is
made again (from 3° a new stack, after the reconnection a new fake MCU), up to
``ATTEMPTS`` times; a tilt whose every attempt stalled and fell is reported as a skip with
that evidence, not a failure. The same for the 250 ms: a delay within it passes; a longer
one fails unless the test saw the controller's commands stop for more than
``KILL_STALL_S`` around that kill, or the controller computing ticks from late samples in
the second before it (the last samples then reach it long after their stamps).

The controller says ``controller/ready`` itself (true while it is armed and commanding);
the driver holds the fake's bike until it has seen it, so the release is the real
controller's doing.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import time

import numpy as np
import pytest
from hardware_support import WAIT_S, Watcher, tilt_deg
from std_srvs.srv import Trigger

from rwbike_bringup import hardware_realtime
from rwbike_control import criteria
from rwbike_control.strategies import STRATEGIES
from rwbike_msgs_py import contract, convert
from rwbike_plant.fake_mcu import command_gaps_s, released_rows, run_time_s

pytestmark = pytest.mark.system

RUN_S = 4.0          # judged run after the release (s of the fake's clock)
SETTLED_DEG = 0.5    # |tilt| over the last second
#: The longest gap between two commands (s) of a run that is evidence, by initial tilt:
#: from 3° (97 % of what ±12 V can catch) a run with 47 ms gaps fell; from 2° runs with
#: 50-300 ms gaps fell and with up to 45 ms stood.
MAX_STALL_S = {3.0: 0.03, 2.0: 0.05}
#: Around the kill: a gap longer than this in the commands the test saw leaves the 250 ms
#: unjudged (the controller itself may have been held up that long).
KILL_STALL_S = 0.15
ATTEMPTS = 2
CSV_POLL_S = 0.2     # how often the test reads the fake's CSV while it waits
STALE_BOUND_S = 0.25
#: Commands (100 Hz) that show the controller at 0 V while the MCU is gone.
ZERO_RUN = 30


class Stack:
    """The four processes of the hardware loop, and the test's view of them."""

    def __init__(self, processes, probe, tmp_path, strategy: str):
        self.processes = processes
        self.watch = Watcher(probe, raw=False)
        self.link = tmp_path / 'tty'
        self.tmp_path = tmp_path
        self.runs = 0
        self.fake = None
        self.driver = processes.start('rwbike_plant', 'driver',
                                      params={'port': str(self.link),
                                              'diagnostics_period_s': 0.2})
        self.filter = processes.start('rwbike_imu', 'complementary_filter')
        # Reports every 0.1 s: the stale-tick count over a run (loop_support.StaleTickLog).
        self.controller = processes.start('rwbike_control', 'controller',
                                          params={'strategy': strategy,
                                                  'diagnostics_period_s': 0.1})
        self._arm = probe.node.create_client(Trigger, f'/{contract.CONTROLLER_NODE}/arm')
        self._arm_asked = 0.0

    def rearm_if_fallen(self) -> None:
        """A bike that fell in a stalled run latches the controller FALLEN until it is armed
        upright: ask ``~/arm`` once the new MCU's held bike is in (as a user would)."""
        loop = self.watch.diagnostics.get('controller: control loop')
        if loop is None or loop[2].get('supervisor_state') != 'FALLEN' \
                or time.monotonic() - self._arm_asked < 0.5:
            return   # (asked again every 0.5 s: refused while its input is still stale)
        if self.watch.driver_value('connected') == 'True' and self._arm.service_is_ready():
            self._arm.call_async(Trigger.Request())
            self._arm_asked = time.monotonic()

    def start_fake(self, tilt: float) -> None:
        self.runs += 1
        self.tilt = tilt
        self.truth = self.tmp_path / f'truth-{self.runs}.csv'
        proc = self.processes.start('rwbike_plant', 'fake_mcu', '--link', str(self.link),
                                    '--tilt-deg', str(tilt), '--log-csv', str(self.truth))
        self.watch.wait(lambda: self.link.is_symlink() or proc.poll() is not None, 'the link')
        self.fake = proc

    def kill_fake(self) -> float:
        """SIGKILL the fake MCU and remove its device node; the wall time of the kill."""
        os.kill(self.fake.pid, signal.SIGKILL)
        killed = time.monotonic()
        self.killed_ns = time.time_ns()   # the same instant on the nodes' (system) clock
        self.fake.wait(timeout=10)
        self.link.unlink()
        return killed

    def run_until(self, seconds: float) -> None:
        """Spin until the fake's bike has been let go for ``seconds`` (its clock)."""
        polled = [0.0]

        def done():
            self.rearm_if_fallen()
            now = time.monotonic()
            if now - polled[0] < CSV_POLL_S:
                return False
            polled[0] = now
            for name, proc in (('driver', self.driver), ('filter', self.filter),
                               ('controller', self.controller), ('fake_mcu', self.fake)):
                assert proc.poll() is None, f'{name} died\n{self.processes.log_tails()}'
            return run_time_s(self.truth) >= seconds
        self.watch.wait(done, f'{seconds:g} s of balancing', timeout=WAIT_S + 2 * seconds)

    def free_rows(self) -> list[dict]:
        rows = released_rows(self.truth)
        t0 = float(rows[0]['time_s'])
        return [r for r in rows if float(r['time_s']) - t0 <= RUN_S + 1e-9]

    def stall(self, rows: list[dict]) -> str | None:
        """Why this run is not evidence (the loop stalled), or None."""
        gaps = command_gaps_s(rows)
        if gaps and max(gaps) > MAX_STALL_S[self.tilt]:
            return f'{max(gaps) * 1e3:.0f} ms between two commands'
        t_free = float(rows[0]['host_time_s']) * 1e9
        t_end = float(rows[-1]['host_time_s']) * 1e9
        if any(t_free <= t <= t_end and 'stale' in v.get(contract.DIAG_KEY_FAULT, '')
               for t, v in self.watch.changes):
            return 'the controller saw stale input'
        behind = self.watch.stale_ticks.between(int(t_free), int(t_end))
        if behind:
            return (f'the controller computed {behind} ticks from samples older than its '
                    f'stale timeout (its input queued up behind real time)')
        return None

    def stop(self) -> None:
        for proc in (self.controller, self.filter, self.driver, self.fake):
            if proc is not None:
                self.processes.stop(proc, signal.SIGINT)
        self.watch.close()


def failure(stack: Stack, rows: list[dict], label: str) -> str | None:
    """Why the run did not balance (it went beyond its start, or did not settle), or None."""
    t = np.array([float(r['time_s']) for r in rows])
    t -= t[0]
    tilt = np.array([tilt_deg(r) for r in rows])
    top = np.abs(tilt).max()
    if top >= stack.tilt + 0.5:
        return f'{label}: |tilt| up to {top:.2f}°'
    tail = np.abs(tilt[t >= t[-1] - 1.0]).max()
    if tail >= SETTLED_DEG:
        return f'{label}: |tilt| {tail:.3f}° in the last second'
    c = criteria.evaluate(t[t <= 3.0], np.radians(tilt[t <= 3.0]))
    print(f'{label}: {c.as_dict()}')
    return None


def check_stale_stop(stack: Stack, killed: float, changes_before: int) -> str | None:
    """After the kill: the controller commands 0 V within 250 ms (None), or why not judged."""
    w = stack.watch

    def stale_report():
        return next(((t, v) for t, v in w.changes[changes_before:]
                     if 'stale' in v.get(contract.DIAG_KEY_FAULT, '')), None)
    w.wait(lambda: stale_report() is not None, 'the controller going stale')
    w.wait(lambda: w.driver_value('connected') == 'False', 'the driver seeing the loss')
    stale_ns, values = stale_report()
    assert values['voltage_last_v'] == '0', values
    # 0 V from then on: once the commands that were on their way have come (a run of
    # ZERO_RUN at 0 V), the next ZERO_RUN are all 0 V too.
    w.wait(lambda: len(w.voltages) >= ZERO_RUN
           and not any(w.voltages[-ZERO_RUN:]), f'{ZERO_RUN} commands at 0 V')
    since = len(w.voltages)
    w.wait(lambda: len(w.voltages) >= since + ZERO_RUN, f'{ZERO_RUN} more commands')
    assert all(v == 0.0 for v in w.voltages[since:]), w.voltages[since:]
    last_sample_ns = max(convert.stamp_to_ns(m.header.stamp) for m in w.filtered)
    delay_s = (stale_ns - last_sample_ns) * 1e-9
    if delay_s <= STALE_BOUND_S:
        return None
    # The last samples may have reached the controller long after their stamps (a loop
    # behind real time): it could only see the loss once they stopped coming.
    behind = w.stale_ticks.between(stack.killed_ns - 1_000_000_000, stack.killed_ns)
    if behind:
        return (f'not judged: 0 V {delay_s:.3f} s after the last sample, and in the second '
                f'before the kill the controller computed {behind} ticks from samples older '
                f'than its stale timeout')
    arrivals = [a for a in w.voltage_wall if a >= killed - 0.2][:40]
    gaps = np.diff(arrivals)
    assert len(gaps) and gaps.max() > KILL_STALL_S, \
        f'0 V only {delay_s:.3f} s after the last sample\n{stack.processes.log_tails()}'
    return (f'not judged: 0 V {delay_s:.3f} s after the last sample, and the commands '
            f'stopped for {gaps.max() * 1e3:.0f} ms around the kill')


def balance(stack: Stack, tilt: float, label: str) -> str | None:
    """One run of a new fake MCU held at ``tilt``: None if it balanced; why it is not
    evidence if it did not and the host stalled it; a failed test otherwise."""
    stack.start_fake(tilt)
    stack.run_until(RUN_S)
    rows = stack.free_rows()
    failed = failure(stack, rows, f'{label} from {tilt:g}° (MCU {stack.runs})')
    if failed is None:
        return None
    stall = stack.stall(rows)
    assert stall is not None, f'{failed}\n{stack.processes.log_tails()}'
    return f'{failed}, after {stall}'


@pytest.mark.parametrize('strategy', STRATEGIES)
def test_the_stack_balances_and_comes_back_after_the_mcu_dies(processes, ros_node, tmp_path,
                                                              strategy):
    not_judged, stalls = [], []
    # From 3°, on a stack started afresh: the filter calibrates while the bike is held.
    for attempt in range(ATTEMPTS):
        folder = tmp_path / f'attempt-{attempt}'
        folder.mkdir()
        stack = Stack(processes, ros_node, folder, strategy)
        try:
            stalls.append(balance(stack, 3.0, strategy))
        except BaseException:
            stack.stop()
            raise
        if stalls[-1] is None:
            break
        stack.stop()
    else:
        pytest.skip(f'3°: every attempt stalled and fell: {stalls}')
    # Kill the MCU; a new one on the same link, from 2° (after a reconnection the filter
    # starts again from the accelerometer, ~0.2° of noise: 3° leaves no margin for it).
    w = stack.watch
    stalls, stale_checks = [], []
    try:
        for _ in range(ATTEMPTS):
            changes_before = len(w.changes)
            killed = stack.kill_fake()
            stale_checks.append(check_stale_stop(stack, killed, changes_before))
            stalls.append(balance(stack, 2.0, f'{strategy} after a reconnection'))
            if stalls[-1] is None:
                break
        else:
            not_judged.append(f'2°: every attempt stalled and fell: {stalls}')
        if None not in stale_checks:   # every kill fell on a stall: the 250 ms not judged
            not_judged += stale_checks
        # The driver, the filter and the controller were never restarted. (A fake stalled
        # past the link timeout is one more connection.)
        assert int(w.driver_value('connections', '0')) >= stack.runs
        for proc in (stack.driver, stack.filter, stack.controller):
            assert proc.poll() is None
    finally:
        stack.stop()
    for proc in (stack.driver, stack.filter, stack.controller):
        assert 'Traceback' not in processes.log_text(proc)
    if not_judged:
        pytest.skip('; '.join(not_judged))


def test_the_realtime_comparison_measures_both_stacks_from_their_release(tmp_path):
    """``python -m rwbike_bringup.hardware_realtime`` (docs/hardware.md, In real time): one
    run of each stack, each judged from the instant the bike was let go (the held tilt is
    the window's first sample), criteria of both in the table. The figures themselves are
    the host's as much as the loop's (from 3°, one stall of the host at the wrong moment
    loses the bike), so they are documented, not asserted."""
    runs = hardware_realtime.compare(['lqr'], [3.0], runs=1, log_dir=str(tmp_path))
    assert sorted(r.stack for r in runs) == sorted(hardware_realtime.STACKS)
    for r in runs:
        truth = (tmp_path / f'lqr-3-0-{"run_link" if r.stack == "link" else "run_simulated"}'
                 / 'truth.csv')
        rows = (released_rows(truth) if r.stack == 'link'
                else list(csv.DictReader(truth.open())))
        assert math.degrees(float(rows[0]['tilt_rad'])) == pytest.approx(3.0, abs=0.05), r
        assert r.peak_tilt_deg >= 3.0 - 0.05, r
        assert set(r.criteria) == set(hardware_realtime.CRITERIA)
        assert 0 < r.criteria['mae_rad'] < math.inf, r
    rows = hardware_realtime.summary(runs)
    assert [row['criterion'] for row in rows] == list(hardware_realtime.CRITERIA)

