"""Shared fixtures for the Python peer tests (python-can / canopen against our binaries).

Run them inside a private network namespace that has only loopback, because python-can does not
pin its multicast sockets to loopback:

    unshare -rn sh -c 'ip link set lo up; ip route add 239.0.0.0/8 dev lo; .venv/bin/pytest tests/python'
"""

import itertools
import os
import pathlib
import socket

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]

# Each test that asks for a port gets its own, so that tests cannot hear each other.
_ports = itertools.count(45100)


def _interfaces():
    # Asks the kernel about this process's namespace (/sys/class/net may show the host's).
    return sorted(name for _, name in socket.if_nameindex())


@pytest.fixture(scope="session")
def private_netns():
    """Fails unless this runs in a network namespace whose only interface is loopback."""
    ifaces = _interfaces()
    if ifaces != ["lo"]:
        pytest.fail(
            "refusing to send multicast outside a private network namespace "
            f"(interfaces here: {ifaces}); run: unshare -rn sh -c 'ip link set lo up; "
            "ip route add 239.0.0.0/8 dev lo; .venv/bin/pytest tests/python'"
        )


@pytest.fixture
def udp_port(private_netns):
    """A UDP port for this test's bus, not shared with any other test."""
    return next(_ports)


def _binary(env_var, name):
    path = pathlib.Path(os.environ.get(env_var, REPO / "target" / "debug" / name))
    if not path.is_absolute():
        path = REPO / path
    if not path.exists():
        pytest.fail(f"{path} not found: build it (cargo build --bin {name}) or set {env_var}")
    return str(path)


@pytest.fixture(scope="session")
def rigcan_bin():
    """Path of the `rigcan` CLI (env RIGCAN_BIN, default target/debug/rigcan)."""
    return _binary("RIGCAN_BIN", "rigcan")
