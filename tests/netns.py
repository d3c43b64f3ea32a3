"""Two "hosts" on one machine: network namespaces joined by a veth pair, for tests that cut a link.

``two_hosts()`` creates namespaces ``a`` and ``b`` (names unique per test run: the pid and a counter, so
several runs share the machine), a veth pair ``veth-a`` (in ``a``, ``10.213.k.1/24``) and ``veth-b`` (in ``b``,
``.2/24``) created directly inside them (no interface name ever exists in the root namespace), loopback up
in both and multicast on the veth. ``link_down()`` sets ``veth-a`` down: ``veth-b`` loses its carrier, like
a pulled cable, while each namespace keeps its loopback (nodes on one host still talk to each other);
``link_up()`` brings it back. Each returns a ``Span``: the change happened between its ``start`` and ``end``
(the ``ip`` command's run, long on a loaded machine). On leaving the block every process still inside either
namespace is killed and both namespaces are deleted (the veth pair goes with them), whatever the test did; a
namespace left by a killed run (its pid gone) is removed by the next run.

DDS across the link (``cross_host_env``): Fast DDS discovers by multicast (239.255.0.1, the SIMPLE
discovery default; ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``), which the veth carries, and sends data by
unicast UDP to the peer's veth address. ``ip netns exec`` shares ``/dev/shm`` between the namespaces, but
Fast DDS 2.14 (the wheels') uses shared memory only between participants of one host id, which it derives
from the host's IPv4 addresses: those of the two namespaces differ, so with the default transports
(``shared_memory=True``, as deployed) nodes of one namespace talk over shared memory and the two namespaces
over UDP only; ``shared_memory=False`` (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``) sends everything over UDP
(within a namespace over its loopback). tests/test_cross_host.py proves for both that nothing crosses a cut
link.

Known effect of a cut (measured, Fast DDS 2.14 defaults): datagrams to the unreachable peer wait in the
kernel's ARP queue, charged to the sending participant's UDP socket; once its send buffer (212992 B) is
full, Fast DDS's blocking send blocks ``publish()`` until the link returns or ARP gives up, for any
publisher of that participant, whatever the topic's reliability. A node that publishes at a high rate to the
other host (the simulator's /clock and odometry) stalls about 1-2 s into a cut.

``namespaces_unavailable()`` says why namespaces cannot be used here (not root, no ``ip``, ``ip netns add``
refused), or None; a test skips with that reason.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ros_harness import NodeProcess, ros_env

__all__ = ["Host", "HostPair", "Span", "namespaces_unavailable", "two_hosts", "cross_host_env"]

_PREFIX = "hpfnav"
_NAME = re.compile(rf"^{_PREFIX}-(\d+)-(\d+-[ab]|probe)$")
_COUNTER = itertools.count()
#: Seconds an ``ip`` command may take.
_IP_TIMEOUT_S = 10.0


def _ip_binary() -> str | None:
    return shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip", "/bin/ip")
                                       if os.access(p, os.X_OK)), None)


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    ip = _ip_binary()
    if ip is None:
        raise RuntimeError("no `ip` command (iproute2)")
    proc = subprocess.run([ip, *args], capture_output=True, text=True, timeout=_IP_TIMEOUT_S)
    if check and proc.returncode != 0:
        raise RuntimeError(f"`ip {' '.join(args)}` failed ({proc.returncode}): {proc.stderr.strip()}")
    return proc


@functools.cache
def namespaces_unavailable() -> str | None:
    """Why network namespaces with a veth pair cannot be made here, or None when they can (checked once)."""
    if not sys.platform.startswith("linux"):
        return f"network namespaces are Linux only (platform {sys.platform})"
    if os.geteuid() != 0:
        return f"network namespaces need root (euid {os.geteuid()})"
    if _ip_binary() is None:
        return "no `ip` command (iproute2) to make network namespaces"
    probe = f"{_PREFIX}-{os.getpid()}-probe"
    try:
        _ip("netns", "add", probe)
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        _ip("netns", "del", probe, check=False)  # a half-made one
        return f"`ip netns add` is not allowed here: {exc}"
    try:
        _ip("-n", probe, "link", "add", "probe-a", "type", "veth", "peer", "name", "probe-b")
        _ip("-n", probe, "link", "set", "lo", "up")
        ip = _ip_binary()
        assert ip is not None
        done = subprocess.run([ip, "netns", "exec", probe, sys.executable, "-c", "pass"], capture_output=True,
                              text=True, timeout=30)
        if done.returncode != 0:
            return f"`ip netns exec` is not allowed here: {done.stderr.strip()}"
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        return f"a veth pair cannot be made in a network namespace here: {exc}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


@dataclass(frozen=True)
class Span:
    """When a link changed state: at some instant in [start, end], monotonic seconds (the ``ip`` command's run)."""

    start: float
    end: float


@dataclass(frozen=True)
class Host:
    """One end: a network namespace, its veth interface and that interface's address."""

    netns: str
    interface: str
    address: str

    def argv(self, argv: list[str]) -> list[str]:
        """``argv`` run inside this namespace (``ip netns exec`` execs it: the pid is the command's own)."""
        ip = _ip_binary()
        assert ip is not None
        return [ip, "netns", "exec", self.netns, *argv]

    def popen(self, argv: list[str], env: dict[str, str], **kwargs) -> subprocess.Popen:
        """Start ``argv`` inside this namespace with ``env``."""
        return subprocess.Popen(self.argv(argv), env=env, **kwargs)

    def start(self, argv: list[str], env: dict[str, str], log_dir: Path, name: str | None = None) -> NodeProcess:
        """Start ``argv`` inside this namespace as a ros_harness NodeProcess (output kept, stopped at session end)."""
        return NodeProcess(self.argv(argv), env, log_dir, name or Path(argv[0]).name)

    def pids(self) -> list[int]:
        """Processes running inside this namespace."""
        return _netns_pids(self.netns)


@dataclass(frozen=True)
class HostPair:
    """Two hosts joined by one veth pair; the link is cut and restored at ``a``'s end."""

    a: Host
    b: Host

    def link_down(self) -> Span:
        """Cut the link (``a``'s end down, ``b``'s loses carrier); returns when (monotonic) that happened."""
        start = time.monotonic()
        _ip("-n", self.a.netns, "link", "set", self.a.interface, "down")
        return Span(start, time.monotonic())

    def link_up(self) -> Span:
        """Restore the link; returns when (monotonic): ``end`` once both ends have their carrier again."""
        start = time.monotonic()
        _ip("-n", self.a.netns, "link", "set", self.a.interface, "up")
        self.wait_for_carrier()
        return Span(start, time.monotonic())

    def wait_for_carrier(self, timeout_s: float = 5.0) -> None:
        """Return once both ends have a carrier; RuntimeError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not self.link_is_up():
            if time.monotonic() > deadline:
                raise RuntimeError(f"veth pair {self.a.interface}/{self.b.interface} has no carrier after "
                                   f"{timeout_s:g} s")
            time.sleep(0.01)

    def link_is_up(self) -> bool:
        """Whether both ends have a carrier."""
        return all("LOWER_UP" in _ip("-n", h.netns, "-br", "link", "show", h.interface).stdout
                   for h in (self.a, self.b))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _netns_pids(netns: str) -> list[int]:
    return [int(p) for p in _ip("netns", "pids", netns, check=False).stdout.split()]


def _remove(netns: str) -> None:
    """Kill what still runs inside ``netns`` (only processes a test started there), then delete it."""
    for _ in range(3):
        pids = _netns_pids(netns)
        if not pids:
            break
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.1)
    _ip("netns", "del", netns, check=False)


def _sweep_stale() -> None:
    """Delete this harness's namespaces whose creating process is gone (a run that was killed)."""
    out = _ip("netns", "list", check=False).stdout
    for line in out.splitlines():
        name = line.split()[0] if line.split() else ""
        m = _NAME.match(name)
        if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
            _remove(name)


@contextlib.contextmanager
def two_hosts() -> Iterator[HostPair]:
    """Two namespaces joined by a veth pair (see the module docstring); both deleted on leaving the block.

    Raises
    ------
    RuntimeError
        When namespaces are not allowed here (``namespaces_unavailable()`` names the reason) or a step fails.
    """
    reason = namespaces_unavailable()
    if reason is not None:
        raise RuntimeError(reason)
    _sweep_stale()
    k = next(_COUNTER)
    base = f"{_PREFIX}-{os.getpid()}-{k}"
    subnet = f"10.213.{(os.getpid() + k) % 250 + 1}"
    pair = HostPair(Host(f"{base}-a", "veth-a", f"{subnet}.1"), Host(f"{base}-b", "veth-b", f"{subnet}.2"))
    created: list[str] = []
    try:
        for host in (pair.a, pair.b):
            _ip("netns", "add", host.netns)
            created.append(host.netns)
        _ip("link", "add", pair.a.interface, "netns", pair.a.netns, "type", "veth",
            "peer", "name", pair.b.interface, "netns", pair.b.netns)
        for host in (pair.a, pair.b):
            _ip("-n", host.netns, "addr", "add", f"{host.address}/24", "dev", host.interface)
            _ip("-n", host.netns, "link", "set", "lo", "up")
            _ip("-n", host.netns, "link", "set", host.interface, "multicast", "on", "up")
        pair.wait_for_carrier()
        yield pair
    finally:
        for netns in created:
            _remove(netns)


def cross_host_env(domain: int, *, shared_memory: bool = True, **extra: str) -> dict[str, str]:
    """ros_harness.ros_env for a node on one of the hosts: discovery over the subnet (see the module docstring).

    ``shared_memory`` False: UDP only, within a namespace as well. ``extra`` is applied last.
    """
    env = ros_env(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "DEFAULT" if shared_memory else "UDPv4"
    # a profile from the caller's environment could bring other transports or peers in
    for name in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_FASTRTPS_USE_QOS_FROM_XML",
                 "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER"):
        env.pop(name, None)
    env.update(extra)
    return env
