"""Campaigns on a TLS-only Dask scheduler, and every way of failing to reach one.

A scheduler and a worker run as processes of their own (``dask scheduler --protocol tls``,
``dask worker``) on 127.0.0.1 with a self-signed certificate made here, their TLS settings
given as DASK_DISTRIBUTED__COMM__TLS__* environment variables; the campaign's client gets
its settings through ``dask.config.set``. Each failure must end in one line naming the
address and the reason in words, and exit status 2 from the command line.
"""
import importlib.util
import json
import logging
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

if importlib.util.find_spec("distributed") is None:  # any other import problem is a failure
    pytest.skip("Dask is the campaign extra: pip install 'quadmpc[campaign]'", allow_module_level=True)

import dask  # noqa: E402

import quadmpc  # noqa: E402
from quadmpc.campaign import run_campaign  # noqa: E402
from quadmpc.campaign.flight import null_flight  # noqa: E402
from quadmpc.campaign.scheduler import SchedulerError  # noqa: E402
from quadmpc.cli import main  # noqa: E402

SC = "aggressive-disturbed"
T_SHORT = 1.0      # s, flight length
START_S = 60.0     # s, at most to start a scheduler or a worker


def _self_signed(folder, name):
    """(certificate, key) PEM files of a self-signed certificate for 127.0.0.1."""
    cert, key = folder / f"{name}.pem", folder / f"{name}-key.pem"
    if shutil.which("openssl"):
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key),
                        "-out", str(cert), "-days", "2", "-subj", f"/CN={name}",
                        "-addext", "subjectAltName=IP:127.0.0.1"], check=True, capture_output=True)
    elif importlib.util.find_spec("cryptography") is not None:
        from distributed import Security
        sec = Security.temporary()   # one self-signed certificate for every role, in memory
        cert.write_text(sec.tls_ca_file)
        key.write_text(sec.tls_scheduler_key)
    else:
        pytest.skip("neither openssl nor the cryptography package is there to make a certificate")
    return str(cert), str(key)


def _tls_config(cert, key, ca=None):
    """Dask's configuration of a cluster whose every role uses ``cert``, trusting ``ca``."""
    out = {"distributed.comm.tls.ca-file": ca or cert}
    for role in ("scheduler", "worker", "client"):
        out[f"distributed.comm.tls.{role}.cert"] = cert
        out[f"distributed.comm.tls.{role}.key"] = key
    return out


def _env(config):
    """The environment of a scheduler or worker process with ``config`` as DASK_* variables."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(quadmpc.__file__).parents[1]), env.get("PYTHONPATH", "")])
    for k, v in config.items():
        env["DASK_" + k.upper().replace(".", "__").replace("-", "_")] = str(v)
    return env


def _wait(predicate, what, procs):
    deadline = time.monotonic() + START_S
    while not predicate():
        for p in procs:
            assert p.poll() is None, f"{what}: a process ended with status {p.returncode}"
        assert time.monotonic() < deadline, f"{what}: not within {START_S} s"
        time.sleep(0.05)


class TLSCluster:
    """A TLS-only scheduler and one single-threaded worker, as processes."""

    def __init__(self, folder, config):
        self.config = config
        folder.mkdir(parents=True, exist_ok=True)
        env = _env({**config, "distributed.comm.require-encryption": True})
        info = folder / "scheduler.json"
        logs = [open(folder / "scheduler.log", "wb"), open(folder / "worker.log", "wb")]
        self.scheduler = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--protocol", "tls", "--host", "127.0.0.1",
             "--port", "0", "--dashboard-address", ":0", "--scheduler-file", str(info)],
            env=env, stdout=subprocess.DEVNULL, stderr=logs[0])
        self.worker = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(info), "--nthreads", "1",
             "--no-nanny", "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=logs[1])
        for f in logs:
            f.close()
        procs = (self.scheduler, self.worker)
        try:
            _wait(lambda: info.exists() and info.stat().st_size > 0, "the TLS scheduler", procs)
            self.address = json.loads(info.read_text())["address"]
            from dask.distributed import Client
            with dask.config.set(self.client_config()):
                with Client(self.address, timeout=START_S, set_as_default=False) as c:
                    c.wait_for_workers(1, timeout=START_S)
        except BaseException:
            self.close()
            raise

    def client_config(self):
        return {**self.config, "distributed.comm.require-encryption": True}

    @property
    def port(self):
        return int(self.address.rsplit(":", 1)[1])

    def close(self):
        for p in (self.worker, self.scheduler):
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
            p.wait()


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("certs")
    return {"good": _self_signed(folder, "cluster"), "other": _self_signed(folder, "stranger")}


@pytest.fixture(scope="module")
def tls_cluster(certs, tmp_path_factory):
    c = TLSCluster(tmp_path_factory.mktemp("tls-cluster"), _tls_config(*certs["good"]))
    yield c
    c.close()


def _flights(path):
    db = sqlite3.connect(path)
    try:
        return db.execute("SELECT seed, status FROM flights ORDER BY seed").fetchall()
    finally:
        db.close()


def test_campaign_on_a_tls_scheduler_flies_and_stores_its_flights(tls_cluster, tmp_path):
    assert tls_cluster.address.startswith("tls://")
    with dask.config.set(tls_cluster.client_config()):
        res = run_campaign(SC, 2, scheduler=tls_cluster.address, out=tmp_path, t_final=T_SHORT, plots=False)
    assert res.computed == 2 and res.workers == 1 and res.lost == []
    assert _flights(tmp_path / "campaign.sqlite") == [(0, "ok"), (1, "ok")]


def _cli_error(capfd, tmp_path, address, config):
    """The one stderr line of ``quadmpc campaign --scheduler address`` under ``config``."""
    capfd.readouterr()
    with dask.config.set(config):
        status = main(["campaign", SC, "--runs", "2", "--scheduler", address, "--out", str(tmp_path), "--quiet"])
    err = capfd.readouterr().err.strip().splitlines()
    assert status == 2, err
    assert len(err) == 1 and err[0].startswith(f"quadmpc: error: cannot reach the Dask scheduler at '{address}': "), err
    assert "<" not in err[0] and "object at" not in err[0], err   # no reprs of distributed's objects
    return err[0].split(f"'{address}': ", 1)[1]


def test_wrong_scheme_to_a_tls_scheduler_is_one_line_exit_2(tls_cluster, tmp_path, capfd):
    tcp = f"tcp://127.0.0.1:{tls_cluster.port}"
    why = _cli_error(capfd, tmp_path, tcp, tls_cluster.client_config())
    assert "requires encryption (distributed.comm.require-encryption)" in why and "tls://" in why
    # without require-encryption the client does try, and the TLS scheduler drops the connection
    why = _cli_error(capfd, tmp_path, tcp, {**tls_cluster.config, "distributed.comm.require-encryption": False})
    assert why.startswith("the scheduler closed the connection during the handshake") and "tls://" in why
    why = _cli_error(capfd, tmp_path, f"foo://127.0.0.1:{tls_cluster.port}", tls_cluster.client_config())
    assert why.startswith("unknown address scheme 'foo://'") and "tls://" in why
    assert _flights(tmp_path / "campaign.sqlite") == []   # nothing flown, nothing stored


def test_refused_tls_is_one_line_exit_2(tls_cluster, certs, tmp_path, capfd):
    addr = tls_cluster.address
    why = _cli_error(capfd, tmp_path, addr, {"distributed.comm.tls.ca-file": None,
                                             "distributed.comm.tls.client.cert": None,
                                             "distributed.comm.tls.client.key": None})
    assert why.startswith("tls:// needs certificates in Dask's configuration: distributed.comm.tls.ca-file")
    stranger, stranger_key = certs["other"]
    # the client trusts a CA that did not sign the scheduler's certificate
    why = _cli_error(capfd, tmp_path, addr, {**tls_cluster.client_config(), "distributed.comm.tls.ca-file": stranger})
    assert why.startswith("TLS refused: the scheduler's certificate is not signed by the CA of "
                          "distributed.comm.tls.ca-file (certificate verify failed: self-signed certificate")
    # the scheduler does not trust the client's certificate
    why = _cli_error(capfd, tmp_path, addr, {**tls_cluster.client_config(),
                                             "distributed.comm.tls.client.cert": stranger,
                                             "distributed.comm.tls.client.key": stranger_key})
    # (TLS 1.3: the scheduler's refusal reaches the client as an alert or as the end of the stream)
    assert why.startswith("TLS refused by the scheduler: ") and "distributed.comm.tls.client.cert" in why, why
    why = _cli_error(capfd, tmp_path, addr, {**tls_cluster.client_config(), "distributed.comm.tls.client.key": stranger_key})
    assert why == "the TLS files of Dask's configuration cannot be loaded (key values mismatch)"
    missing = str(tmp_path / "no-such.pem")
    why = _cli_error(capfd, tmp_path, addr, {**tls_cluster.client_config(), "distributed.comm.tls.ca-file": missing})
    assert why == f"distributed.comm.tls.ca-file '{missing}' cannot be read (No such file or directory)"


def _unused_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_malformed_address_is_one_line_exit_2(tmp_path, capfd):
    assert _cli_error(capfd, tmp_path, "127.0.0.1", {}) == "missing port number in address '127.0.0.1'"


def test_nothing_listening_is_one_line_exit_2_after_the_timeout(tls_cluster, tmp_path, capfd):
    t0 = time.monotonic()
    why = _cli_error(capfd, tmp_path, f"tls://127.0.0.1:{_unused_port()}", tls_cluster.client_config())
    # (the reason's end is the last attempt's: refused, or cut short by the deadline)
    assert why.startswith("no answer within 5 s"), why
    assert 5.0 <= time.monotonic() - t0 < 10.0   # distributed retries a refused connection until the timeout
    # a port that accepts connections and never answers
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        addr = f"tls://127.0.0.1:{silent.getsockname()[1]}"
        with dask.config.set(tls_cluster.client_config()), pytest.raises(SchedulerError) as e:
            run_campaign(SC, 2, scheduler=addr, out=tmp_path / "short", t_final=T_SHORT, scheduler_timeout=1.0,
                         plots=False)
    assert str(e.value) == f"cannot reach the Dask scheduler at '{addr}': no answer within 1 s " \
                           "(is a scheduler running at that address?)"


class _Notes(logging.Handler):
    def __init__(self):
        super().__init__(logging.NOTSET)
        self.lines = []

    def emit(self, record):
        self.lines.append(f"{record.name} {record.levelname}: {record.getMessage()}")


def test_scheduler_that_goes_away_keeps_what_was_flown_and_the_rerun_resumes(tls_cluster, tmp_path, capfd):
    doomed = TLSCluster(tmp_path / "doomed", tls_cluster.config)
    stored_when_killed = []

    def kill_after_two(done, total, failed):  # called once a flight is stored; one flight in flight at a time
        if done == 2 and doomed.scheduler.poll() is None:
            stored_when_killed.append(_flights(tmp_path / "c" / "campaign.sqlite"))
            doomed.scheduler.send_signal(signal.SIGKILL)
            doomed.scheduler.wait()

    notes = _Notes()   # what distributed's own handler (on the "distributed" logger) would print
    logging.getLogger("distributed").addHandler(notes)
    capfd.readouterr()
    try:
        with dask.config.set(tls_cluster.client_config()), pytest.raises(SchedulerError) as e:
            run_campaign(SC, 4, scheduler=doomed.address, out=tmp_path / "c", t_final=T_SHORT, flight=null_flight,
                         plots=False, batch=1, window=1, progress=kill_after_two)
    finally:
        logging.getLogger("distributed").removeHandler(notes)
        doomed.close()
    assert str(e.value) == (f"lost the Dask scheduler at '{doomed.address}' mid-campaign: the connection to it "
                            "closed; 2 flights are stored, run the same command again to fly the rest")
    # the closed connection and the failed reconnection are said once, by the error, not logged too
    assert capfd.readouterr().err == "" and notes.lines == [], notes.lines
    assert _flights(tmp_path / "c" / "campaign.sqlite") == stored_when_killed[0] == [(0, "ok"), (1, "ok")]
    with dask.config.set(tls_cluster.client_config()):
        again = run_campaign(SC, 4, scheduler=tls_cluster.address, out=tmp_path / "c", t_final=T_SHORT,
                             flight=null_flight, plots=False)
    assert again.computed == 2
    assert _flights(tmp_path / "c" / "campaign.sqlite") == [(s, "ok") for s in range(4)]
