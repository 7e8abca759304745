"""Where DDS traffic may go: loopback (the default) or the network mode (no ROS imports).

**Loopback** (default): every process of a run talks Fast DDS over UDPv4 on 127.0.0.1 only, with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (``actuation_core/config/fastdds_loopback.xml``).

**Network mode**, for an FCC (or any node) on another computer: set, on every host,

- ``ACTUATION_DDS_ADDRESS``: this host's IPv4 address on the network the hosts share; Fast DDS
  uses that interface only (no loopback, no shared memory, no other interface);
- ``ACTUATION_DDS_PEERS``: the other hosts' addresses, comma separated.

``ACTUATION_DDS_ADDRESS`` must be an address of this host (:func:`check_local`: ``env.sh`` and the
runner refuse another, naming it). Discovery is unicast to those addresses (this host's own
included, for its other processes) and multicast is off, so nothing goes to any other address. :func:`network_profile` writes the Fast
DDS profile; ``source scripts/env.sh`` (and every process a runner starts, through
``actuation_core.ros.loopback_env``) uses it with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``,
which leaves discovery to the profile. Every host must use the same ``ROS_DOMAIN_ID``; allow UDP
ports 7400 + 250 * domain .. + 250 between the hosts.

    ACTUATION_DDS_ADDRESS=10.0.0.2 ACTUATION_DDS_PEERS=10.0.0.1 python -m actuation_core.dds
    # prints the path of the profile it wrote
"""
from __future__ import annotations

import hashlib
import ipaddress
import os
import socket
import sys
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

__all__ = ["ADDRESS_VAR", "PEERS_VAR", "network_mode", "check_local", "network_profile", "write_network_profile",
           "DDSConfigError"]

ADDRESS_VAR, PEERS_VAR = "ACTUATION_DDS_ADDRESS", "ACTUATION_DDS_PEERS"
#: DDS participants per host that unicast discovery reaches (Fast DDS's default is 4; a run has 6 to 8)
MAX_PARTICIPANTS_PER_HOST = 32


class DDSConfigError(ValueError):
    """The network mode's variables are not valid addresses; the message names the variable."""


def _address(text: str, var: str) -> str:
    try:
        a = ipaddress.IPv4Address(text.strip())
    except ValueError:
        raise DDSConfigError(f"{var} = {text!r}: expected an IPv4 address such as 10.0.0.2") from None
    if a.is_multicast or a.is_unspecified or a.is_loopback:
        raise DDSConfigError(f"{var} = {text!r}: expected this host's unicast address on the shared network "
                             f"(not loopback, multicast or 0.0.0.0; loopback is the default mode)")
    return str(a)


def network_mode(env: Mapping[str, str]) -> tuple[str, tuple[str, ...]] | None:
    """``(address, peers)`` when ``env`` selects the network mode, else None (loopback)."""
    if not env.get(ADDRESS_VAR, "").strip():
        if env.get(PEERS_VAR, "").strip():
            raise DDSConfigError(f"{PEERS_VAR} is set but {ADDRESS_VAR} is not: set this host's address too")
        return None
    address = _address(env[ADDRESS_VAR], ADDRESS_VAR)
    peers = tuple(_address(p, PEERS_VAR) for p in env.get(PEERS_VAR, "").split(",") if p.strip())
    if not peers:
        raise DDSConfigError(f"{ADDRESS_VAR} is set but {PEERS_VAR} is empty: list the other hosts' addresses")
    return address, peers


def check_local(address: str) -> None:
    """Raise :class:`DDSConfigError` unless ``address`` is an address of one of this host's interfaces.

    Fast DDS given an address that is not this host's only logs "All whitelist interfaces were
    filtered out" and goes on without a locator (nothing is discovered, no error): refuse before.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((address, 0))
        except OSError as exc:
            raise DDSConfigError(f"{ADDRESS_VAR} = {address!r} is not an address of this host ({exc.strerror}): "
                                 f"set it to this host's own address on the network it shares with "
                                 f"{PEERS_VAR}") from None


def network_profile(address: str, peers: Sequence[str]) -> str:
    """Fast DDS XML: UDPv4 on ``address`` only, unicast discovery of ``address`` and ``peers``, no multicast."""
    def locators(addresses: Sequence[str]) -> str:
        return "".join(f"\n            <locator><udpv4><address>{a}</address></udpv4></locator>" for a in addresses)

    every = [address] + [p for p in peers if p != address]
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- Network mode of actuation_core (actuation_core/dds.py): UDPv4 on {address} only, discovery by unicast
     to {', '.join(every)}, no multicast, no shared memory. Generated: edit the variables, not this file. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_network</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>{address}</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>{MAX_PARTICIPANTS_PER_HOST}</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="network_udp" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>udp_network</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <defaultUnicastLocatorList>{locators([address])}
        </defaultUnicastLocatorList>
        <builtin>
          <metatrafficUnicastLocatorList>{locators([address])}
          </metatrafficUnicastLocatorList>
          <initialPeersList>{locators(every)}
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def write_network_profile(address: str, peers: Sequence[str], directory: str | os.PathLike[str] | None = None) -> Path:
    """Write :func:`network_profile` to ``directory`` (default: the temporary directory), named by its content."""
    text = network_profile(address, peers)
    folder = Path(directory) if directory else Path(tempfile.gettempdir()) / "actuation_dds"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"fastdds_network_{hashlib.sha256(text.encode()).hexdigest()[:12]}.xml"
    if not path.is_file() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return path


def main() -> int:
    try:
        mode = network_mode(os.environ)
        if mode is not None:
            check_local(mode[0])
    except DDSConfigError as exc:
        print(f"actuation_core.dds: {exc}", file=sys.stderr)
        return 2
    if mode is None:
        print(f"actuation_core.dds: {ADDRESS_VAR} is not set: loopback mode (no profile to write)", file=sys.stderr)
        return 2
    print(write_network_profile(*mode))
    return 0


if __name__ == "__main__":
    sys.exit(main())
