"""Two udp_peer processes exchanging frames both ways; usable as a module or a script.

As a script (e.g. inside ``unshare --net``) it prints one JSON object: the network
interfaces this process sees and what each peer received.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
from pathlib import Path
from typing import IO

PEER = Path(__file__).with_name("udp_peer.py")
A_ID = 0x1A0
B_ID = 0x2B0
# Per-peer budget: interpreter start, imports and the exchange itself.
PEER_TIMEOUT_S = 20.0


def _readline(stream: IO[str] | None) -> str:
    assert stream is not None
    return stream.readline().strip()


def exchange(group: str, port: int, count: int) -> dict[str, object]:
    """Run peers A and B on ``group``:``port``; each sends ``count`` frames to the other."""
    def start(send_id: int, expect_id: int) -> subprocess.Popen[str]:
        cmd = [sys.executable, str(PEER), "--group", group, "--port", str(port),
               "--send-id", hex(send_id), "--count", str(count),
               "--expect-id", hex(expect_id), "--expect", str(count),
               "--timeout-s", "10"]
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    peers = {"a": start(A_ID, B_ID), "b": start(B_ID, A_ID)}
    try:
        # Both buses must be open before either sends, or early frames have no receiver.
        for name, proc in peers.items():
            line = _readline(proc.stdout)
            if line != "ready":
                _, err = proc.communicate(timeout=PEER_TIMEOUT_S)
                msg = f"peer {name} did not start: {line!r} {err}"
                raise RuntimeError(msg)
        for proc in peers.values():
            assert proc.stdin is not None
            proc.stdin.write("go\n")
            proc.stdin.flush()
        results: dict[str, object] = {}
        for name, proc in peers.items():
            out, err = proc.communicate(timeout=PEER_TIMEOUT_S)
            results[name] = {"returncode": proc.returncode, "stderr": err,
                             **json.loads(out.strip().splitlines()[-1])}
    finally:
        for proc in peers.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    results["interfaces"] = sorted(name for _, name in socket.if_nameindex())
    return results


def main() -> int:
    """Run one exchange and print its JSON result."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--group", required=True)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--count", type=int, required=True)
    args = parser.parse_args()
    print(json.dumps(exchange(args.group, args.port, args.count)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
