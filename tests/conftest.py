"""Test-session set-up: DDS isolation, hypothesis profiles, the process helpers.

DDS: every test session takes a ROS domain id no other process on this machine is using
(:func:`_claim_free_domains`; it holds the next id too) and LOCALHOST discovery, before
anything imports rclpy; every process the tests start inherits both through the
environment. So two suites running at once on one machine, a user's own nodes and other
machines never see each other.

Hypothesis: ``make test`` loads the ``deterministic`` profile (``derandomize=True``): the
examples are a function of the test's source, the same on every run, so a failure is
never new by chance. To draw other examples, give a seed or the ``explore`` profile::

    bash scripts/ws.sh python -m pytest tests/test_criteria.py --hypothesis-seed=7
    bash scripts/ws.sh python -m pytest tests/test_criteria.py --hypothesis-profile=explore

A seed gives the same examples again for the same seed (hypothesis ignores a seed when a
profile derandomizes, so :func:`pytest_configure` then switches derandomizing off); the
``explore`` profile draws new ones on every run and keeps failures in ``.hypothesis/``.
Neither profile has a deadline or the too-slow health check: both judge the wall clock,
which on a loaded machine fails by chance.

Processes started through the ``processes`` fixture are stopped by the test (by pid)
whatever the outcome. After every test, :func:`no_process_left_behind` checks that no
process of this session's domain that runs one of the workspace's installed executables is
still alive: one left over would be a stray plant or controller in every later test (a
second ``/diagnostics`` source, a second ``controller/ready``), so it is killed and the test
that left it fails, naming it.
"""

import fcntl
import os
import signal
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

#: Domain ids the tests take from. Fast DDS puts domain d on UDP ports 7400 + 250 d ..
#: + 249; from d = 102 on those fall in Linux's ephemeral range (32768 and up), where any
#: socket may hold them, and 0 is every user's default domain.
TEST_DOMAIN_IDS = range(30, 102)
#: Domains a session holds: ROS_DOMAIN_ID and the next one (`rwbike demo`, which a test
#: runs with its default two jobs, puts its second job in ROS_DOMAIN_ID + 1).
DOMAINS_PER_SESSION = 2
#: UDP ports of one domain (the port of participant p is 7400 + 250 d + 10 + 2 p, + 1).
DOMAIN_PORTS = 250
LOCK_DIR = Path('/tmp')


def _udp_ports_in_use() -> set[int]:
    """Local UDP ports bound on this machine (``/proc/net/udp`` and ``udp6``)."""
    ports = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local = line.split()[1]            # address:port, hex
            ports.add(int(local.rsplit(':', 1)[1], 16))
    return ports


def _lock_domain(domain: int) -> int | None:
    """The open lock file of ``domain`` if this process got it and nothing uses the domain.

    A domain is taken when its lock file (``/tmp/rwbike-test-domain-<id>.lock``) is held by
    another test session (a ``flock`` ends with the process that holds it, however it
    ends) or when any UDP port of the domain is bound: a DDS participant of someone's
    nodes, or of nodes a killed session left behind.
    """
    try:
        fd = os.open(LOCK_DIR / f'rwbike-test-domain-{domain}.lock', os.O_RDWR | os.O_CREAT,
                     0o666)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    first_port = 7400 + DOMAIN_PORTS * domain
    if _udp_ports_in_use() & set(range(first_port, first_port + DOMAIN_PORTS)):
        os.close(fd)                           # closing releases the lock
        return None
    return fd


def _claim_free_domains() -> tuple[int, list[int]]:
    """Lock :data:`DOMAINS_PER_SESSION` consecutive domain ids that nothing else uses.

    Blocks start at multiples of the block size, so two sessions' blocks never overlap.
    Returns the first id and the open lock files, which this session keeps until it ends.
    """
    starts = range(TEST_DOMAIN_IDS.start, TEST_DOMAIN_IDS.stop - DOMAINS_PER_SESSION + 1,
                   DOMAINS_PER_SESSION)
    first = os.getpid() % len(starts)          # concurrent sessions try different ones first
    for i in range(len(starts)):
        start = starts[(first + i) % len(starts)]
        locks = []
        for domain in range(start, start + DOMAINS_PER_SESSION):
            fd = _lock_domain(domain)
            if fd is None:
                break
            locks.append(fd)
        if len(locks) == DOMAINS_PER_SESSION:
            return start, locks
        for fd in locks:
            os.close(fd)
    raise RuntimeError(f'no {DOMAINS_PER_SESSION} free ROS domain ids in '
                       f'{TEST_DOMAIN_IDS.start}..{TEST_DOMAIN_IDS.stop - 1}: each is locked by '
                       f'a test session or has DDS ports bound (see '
                       f'{LOCK_DIR}/rwbike-test-domain-*.lock)')


# Before anything imports rclpy: this session's own DDS domain, discovery on this host only.
# A ROS_DOMAIN_ID of the shell is not kept: it is where the user's own nodes run.
_DOMAIN_ID, _DOMAIN_LOCKS = _claim_free_domains()
os.environ['ROS_DOMAIN_ID'] = str(_DOMAIN_ID)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# The tests freeze (SIGSTOP) and kill (SIGKILL) nodes on purpose. Fast DDS's shared-memory
# transport does not take that well: a peer that dies or stops with its port in use can
# block or crash the others (once, a plant died of SIGSEGV in destroy_node right after the
# test had killed its frozen controller). UDP on the loopback has no such shared state, so
# the session's processes use only that; nodes started by hand keep Fast DDS's default.
os.environ['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'

from rwbike_bringup.probe import Probe  # noqa: E402
from rwbike_bringup.processes import ProcessGroup  # noqa: E402

_NO_WALL_CLOCK = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow],
                      print_blob=True)
settings.register_profile('deterministic', derandomize=True, **_NO_WALL_CLOCK)
settings.register_profile('explore', derandomize=False, **_NO_WALL_CLOCK)
settings.load_profile('deterministic')


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    """Let ``--hypothesis-seed`` take effect: a derandomizing profile would ignore it."""
    if config.getoption('--hypothesis-seed', None) is not None and settings.default.derandomize:
        name = f'{settings.get_current_profile_name()}-seeded'
        settings.register_profile(name, settings.default, derandomize=False)
        settings.load_profile(name)


def pytest_report_header(config):
    last = _DOMAIN_ID + DOMAINS_PER_SESSION - 1
    return f'ROS_DOMAIN_ID {_DOMAIN_ID} (ids {_DOMAIN_ID}..{last} locked), LOCALHOST discovery'


#: The workspace's installed executables live under this directory.
INSTALL_DIR = Path(__file__).resolve().parents[1] / 'install'
#: How long a process stopped at the end of a test may take to be gone (s).
EXIT_GRACE_S = 10.0


def _session_processes() -> dict[int, str]:
    """Processes (pid: command line) of this session's domain running an installed executable."""
    found = {}
    mark = f'ROS_DOMAIN_ID={_DOMAIN_ID}'.encode()
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes()
            environ = (entry / 'environ').read_bytes()
        except OSError:
            continue
        if str(INSTALL_DIR).encode() in cmdline and mark in environ.split(b'\0'):
            found[int(entry.name)] = cmdline.replace(b'\0', b' ').decode(errors='replace')
    return found


@pytest.fixture(autouse=True)
def no_process_left_behind():
    """Fail the test that leaves a process of the workspace running (and kill it)."""
    before = set(_session_processes())
    yield
    deadline = time.monotonic() + EXIT_GRACE_S
    left = {}
    while True:
        left = {pid: cmd for pid, cmd in _session_processes().items() if pid not in before}
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    assert not left, ('the test left processes running (killed now): '
                      + '; '.join(f'{pid}: {cmd[:200]}' for pid, cmd in left.items()))


@pytest.fixture
def processes(tmp_path):
    """Start installed executables as separate processes
    (:class:`rwbike_bringup.processes.ProcessGroup`, logs in the test's ``tmp_path``); all
    are stopped at teardown, by pid."""
    group = ProcessGroup(tmp_path)
    try:
        yield group
    finally:
        group.stop_all()


@pytest.fixture
def ros_node():
    """An rclpy node in the test process (:class:`rwbike_bringup.probe.Probe`), in this
    session's domain, shut down afterwards."""
    probe = Probe('test_probe')
    try:
        yield probe
    finally:
        probe.close()
