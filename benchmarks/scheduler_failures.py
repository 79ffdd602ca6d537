"""What distributed raises for each way of failing to reach a TLS-only scheduler, and the
reason quadmpc gives for it (docs/design/campaigns.md "Secured schedulers and connection failures").

Usage::

    python benchmarks/scheduler_failures.py [--repeat N]

Starts a TLS-only ``dask scheduler`` on 127.0.0.1 (a self-signed certificate made with the
``openssl`` command) and a plain one, then connects ``N`` times per case with ``distributed.comm.connect``,
as the campaign's client does, and prints per case each chain of exception classes seen (how
many times) and :func:`quadmpc.campaign.scheduler.failure_reason` of it.
"""
from __future__ import annotations

import argparse
import asyncio
import collections
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def self_signed(folder, name):
    cert, key = folder / f"{name}.pem", folder / f"{name}-key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
                    "-days", "2", "-subj", f"/CN={name}", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    return str(cert), str(key)


def chain(e):
    out = []
    while e is not None and len(out) < 8:
        reason = getattr(e, "reason", None)
        out.append(type(e).__name__ + (f"[{reason}]" if isinstance(reason, str) else ""))
        e = e.__cause__ or e.__context__
    return " <- ".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    import dask
    from distributed import Security
    from distributed.comm import connect
    from quadmpc.campaign.scheduler import SchedulerError, failure_reason, scheduler_security

    folder = Path(tempfile.mkdtemp())
    cert, key = self_signed(folder, "cluster")
    other, other_key = self_signed(folder, "stranger")
    env = dict(os.environ, DASK_DISTRIBUTED__COMM__TLS__CA_FILE=cert, DASK_DISTRIBUTED__COMM__TLS__SCHEDULER__CERT=cert,
               DASK_DISTRIBUTED__COMM__TLS__SCHEDULER__KEY=key, DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION="True")
    procs = []

    def scheduler(name, protocol, scheduler_env):
        info = folder / f"{name}.json"
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--protocol", protocol, "--host", "127.0.0.1",
             "--port", "0", "--dashboard-address", ":0", "--scheduler-file", str(info)],
            env=scheduler_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        while not info.exists() or info.stat().st_size == 0:
            time.sleep(0.05)
        return json.loads(info.read_text())["address"]

    silent = socket.socket()   # accepts connections (the kernel does) and never answers
    silent.bind(("127.0.0.1", 0))
    silent.listen()
    try:
        tls = scheduler("tls", "tls", env)
        plain = scheduler("plain", "tcp", dict(os.environ))
        port = tls.rsplit(":", 1)[1]
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            unused = s.getsockname()[1]
        good = {"distributed.comm.tls.ca-file": cert, "distributed.comm.tls.client.cert": cert,
                "distributed.comm.tls.client.key": key}
        cases = [
            ("the right certificates", tls, good),
            ("tcp:// to it, require-encryption set", f"tcp://127.0.0.1:{port}",
             {**good, "distributed.comm.require-encryption": True}),
            ("tcp:// to it", f"tcp://127.0.0.1:{port}", good),
            ("foo:// to it", f"foo://127.0.0.1:{port}", good),
            ("tls:// without certificates", tls, {}),
            ("a CA that did not sign the scheduler", tls, {**good, "distributed.comm.tls.ca-file": other}),
            ("a client certificate the scheduler does not trust", tls,
             {**good, "distributed.comm.tls.client.cert": other, "distributed.comm.tls.client.key": other_key}),
            ("a missing CA file", tls, {**good, "distributed.comm.tls.ca-file": str(folder / "none.pem")}),
            ("tls:// to a plain tcp:// scheduler", "tls://" + plain.split("://")[1], good),
            ("an unused port (timeout 1 s)", f"tls://127.0.0.1:{unused}", good),
            ("a port that never answers (timeout 1 s)", f"tls://127.0.0.1:{silent.getsockname()[1]}", good),
        ]
        for name, address, config in cases:
            seen = collections.Counter()
            for _ in range(1 if "timeout" in name else args.repeat):
                with dask.config.set(config):
                    try:
                        security = scheduler_security(address)
                    except SchedulerError as e:
                        seen[f"refused before connecting: {str(e).split(': ', 1)[1]}"] += 1
                        continue
                    connection_args = security.get_connection_args("client")

                async def probe():
                    comm = await connect(address, timeout=1.0, **connection_args)
                    await comm.close()
                try:
                    asyncio.run(probe())
                    seen["connected"] += 1
                except Exception as e:  # noqa: BLE001 - what is raised is what is measured
                    seen[f"{chain(e)} -> {failure_reason(e, address, 1.0)}"] += 1
            print(f"{name} ({address.split('://')[0]}://):")
            for what, n in seen.most_common():
                print(f"  {n:3d} x {what}")
    finally:
        silent.close()
        for p in procs:
            p.kill()
            p.wait()


if __name__ == "__main__":
    main()
