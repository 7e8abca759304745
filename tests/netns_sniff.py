"""Count every frame on one network interface, by protocol and addresses (for tests/test_fcc_network.py).

    python netns_sniff.py IFACE OUT.json

Runs until SIGINT/SIGTERM (root: an AF_PACKET socket), then writes
``{"frames": n, "ipv4": {"SRC>DST": n}, "arp": {"SRC>DST": n}, "other": {"ethertype": n}}``.
"""
from __future__ import annotations

import json
import signal
import socket
import struct
import sys

ETH_P_ALL = 0x0003


def main() -> int:
    iface, out = sys.argv[1], sys.argv[2]
    stop = [False]
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.__setitem__(0, True))
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    s.bind((iface, 0))
    s.settimeout(0.2)
    counts: dict = {"frames": 0, "ipv4": {}, "arp": {}, "other": {}}
    print("sniffing", flush=True)
    while not stop[0]:
        try:
            frame = s.recv(65535)
        except (socket.timeout, InterruptedError):
            continue
        counts["frames"] += 1
        (ethertype,) = struct.unpack("!H", frame[12:14])
        if ethertype == 0x0800:
            key = f"{socket.inet_ntoa(frame[26:30])}>{socket.inet_ntoa(frame[30:34])}"
            counts["ipv4"][key] = counts["ipv4"].get(key, 0) + 1
        elif ethertype == 0x0806:
            key = f"{socket.inet_ntoa(frame[28:32])}>{socket.inet_ntoa(frame[38:42])}"
            counts["arp"][key] = counts["arp"].get(key, 0) + 1
        else:
            counts["other"][hex(ethertype)] = counts["other"].get(hex(ethertype), 0) + 1
    with open(out, "w") as f:
        json.dump(counts, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
