"""Linux network namespaces as separate computers on one subnet, for the several-computers tests.

:func:`why_no_netns` says why namespaces cannot be made here ('' if they can); :func:`subnet_hosts` makes the
topology (:func:`hosts_or_skip`: or skips the test) and removes it again, however the test ends: a bridge
``<tag>br`` (``<subnet>.1/24``) in the root namespace, and per host h a namespace ``<tag>_<h>`` joined to it by a
veth pair (``<tag>h<h>`` on the bridge, ``<tag>n<h>`` inside, with the host's address and a default route via the
bridge). Multicast crosses the bridge (snooping off), so DDS discovery works between the namespaces. ``tag`` and
``subnet`` are named after a leased ROS domain, so two runs never share a topology, and every name stays within
Linux's 15 characters.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence

import pytest


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``ip ARGS`` (iproute2); ``check``: a failure raises, with ip's own message."""
    done = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if check and done.returncode != 0:
        raise AssertionError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done


def why_no_netns(tag: str) -> str:
    """'' if network namespaces can be made here, else why not (platform, root, iproute2, the kernel)."""
    if not sys.platform.startswith("linux"):
        return f"network namespaces are Linux-only (platform {sys.platform})"
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN); run as root to fly the several-computers tests"
    if shutil.which("ip") is None:
        return "the 'ip' tool (iproute2) is not installed"
    probe = ip("netns", "add", f"{tag}_probe", check=False)
    if probe.returncode != 0:
        return f"the kernel refused a network namespace: {probe.stderr.strip()}"
    ip("netns", "del", f"{tag}_probe", check=False)
    return ""


def remove(tag: str, hosts: Sequence[str]) -> None:
    """Remove the namespaces, links and bridge of ``tag`` (what exists of them)."""
    for h in hosts:
        ip("netns", "del", f"{tag}_{h}", check=False)
        ip("link", "del", f"{tag}h{h}", check=False)
    ip("link", "del", f"{tag}br", check=False)


@contextlib.contextmanager
def subnet_hosts(tag: str, subnet: str, hosts: Mapping[str, int]) -> Iterator[dict[str, str]]:
    """The topology of ``tag``: one namespace per host name, host h at ``<subnet>.<hosts[h]>``; yields
    ``{host: address}`` and removes everything on exit (a leftover of a run killed half-way first)."""
    remove(tag, list(hosts))
    bridge = f"{tag}br"
    try:
        ip("link", "add", bridge, "type", "bridge", "mcast_snooping", "0")
        ip("addr", "add", f"{subnet}.1/24", "dev", bridge)
        ip("link", "set", bridge, "up")
        addrs = {}
        for h, last in hosts.items():
            ns, outer, inner = f"{tag}_{h}", f"{tag}h{h}", f"{tag}n{h}"
            ip("netns", "add", ns)
            ip("link", "add", outer, "type", "veth", "peer", "name", inner)
            ip("link", "set", inner, "netns", ns)
            ip("link", "set", outer, "master", bridge)
            ip("link", "set", outer, "up")
            addrs[h] = f"{subnet}.{last}"
            ip("-n", ns, "addr", "add", f"{addrs[h]}/24", "dev", inner)
            ip("-n", ns, "link", "set", inner, "up")
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "route", "add", "default", "via", f"{subnet}.1")
        yield addrs
    finally:
        remove(tag, list(hosts))


def topology_names(prefix: str, octet: int, domain: int) -> tuple[str, str]:
    """(tag, subnet) of the topology of a leased ROS ``domain``: ``<prefix><domain>``, ``10.<octet>.<domain>``."""
    return f"{prefix}{domain}", f"10.{octet}.{domain}"


@contextlib.contextmanager
def hosts_or_skip(tag: str, subnet: str, hosts: Mapping[str, int]) -> Iterator[dict[str, str]]:
    """:func:`subnet_hosts`, or the test skipped with :func:`why_no_netns`'s reason."""
    why = why_no_netns(tag)
    if why:
        pytest.skip(why)
    with subnet_hosts(tag, subnet, hosts) as addrs:
        yield addrs
