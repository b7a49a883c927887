"""The executor on a shared machine (issue 29): the embedded cluster speaks TLS with
credentials of its own, so a client without them is refused (loopback only), and a
plain-TCP scheduler off the loopback is refused unless asked for."""

import os

import pytest

from fishdrake.executor import Executor, is_loopback_host, parse_scheduler_address, plain_tcp_allowed


def cube(x):
    return x ** 3


def write_marker(path):
    with open(path, "w") as f:
        f.write("ran")
    return os.getuid()


REFUSED = (OSError, TimeoutError, TypeError, ValueError)  # what distributed raises for each way of failing


def test_local_cluster_refuses_a_client_without_credentials(tmp_path):
    from distributed import Client
    from distributed.security import Security

    marker = tmp_path / "marker"
    with Executor(workers=1, dashboard_address="127.0.0.1:0", announce=lambda line: None) as executor:
        assert [o.result for o in executor.map(cube, [2, 3])] == [8, 27]  # the executor's own client works
        address = executor._cluster.scheduler_address
        assert address.startswith("tls://127.0.0.1:")
        attempts = {
            "tls, no credentials": dict(address=address),
            "plain tcp to the same port": dict(address=address.replace("tls://", "tcp://")),
            "tls, other temporary credentials": dict(address=address, security=Security.temporary()),
        }
        for what, kwargs in attempts.items():
            with pytest.raises(REFUSED):
                client = Client(kwargs["address"], security=kwargs.get("security"), timeout="3s",
                                set_as_default=False)
                try:  # got in after all: try what the probe did (it must not run)
                    client.submit(write_marker, str(marker), pure=False).result(timeout=10)
                finally:
                    client.close()
                pytest.fail(f"{what}: connected")
        assert not marker.exists()
        # the refusal is about credentials, not reach: with the cluster's own it connects
        with Client(address, security=executor._cluster.security, timeout="30s", set_as_default=False) as own:
            assert own.submit(cube, 4).result(timeout=60) == 64


def test_plain_tcp_off_the_loopback_is_refused_unless_asked_for(monkeypatch):
    monkeypatch.delenv("FISHDRAKE_ALLOW_PLAIN_TCP", raising=False)
    for address in ("10.0.0.5:8786", "tcp://node-3.lab:8786", "tcp://[2001:db8::1]:8786"):
        with pytest.raises(ValueError, match=r"plain-TCP scheduler off this machine is unauthenticated.*"
                                             r"--allow-plain-tcp"):
            parse_scheduler_address(address)
        with pytest.raises(ValueError, match="unauthenticated"):
            Executor(scheduler=address)
        assert parse_scheduler_address(address, allow_plain_tcp=True).startswith("tcp://")
        with plain_tcp_allowed():
            assert Executor(scheduler=address).scheduler.startswith("tcp://")
        assert "FISHDRAKE_ALLOW_PLAIN_TCP" not in os.environ  # put back
    for address in ("127.0.0.1:8786", "localhost:8786", "[::1]:8786", "tcp://127.0.0.2:8786", "tls://node-3.lab:9000"):
        parse_scheduler_address(address)  # loopback, or TLS: accepted
    assert is_loopback_host("127.8.9.1") and is_loopback_host("[::1]") and not is_loopback_host("example.org")


def test_tls_scheduler_without_certificates_in_the_dask_config_is_refused_before_connecting():
    import dask

    with dask.config.set({"distributed.comm.tls.ca-file": None, "distributed.comm.tls.client.cert": None}):
        executor = Executor(scheduler="tls://127.0.0.1:9", announce=lambda line: None)
        with pytest.raises(ValueError, match=r"--scheduler tls://127.0.0.1:9: a TLS scheduler needs your client "
                                             r"certificate in the Dask configuration"):
            executor.start()


def test_cli_refuses_a_plain_tcp_scheduler_elsewhere_before_any_work(tmp_path, capsys, monkeypatch):
    from fishdrake.cli import main

    monkeypatch.delenv("FISHDRAKE_ALLOW_PLAIN_TCP", raising=False)
    args = ["sweep", "--param", "frequency_hz=0.5", "--duration", "11", "--out", str(tmp_path / "x"), "--quiet"]
    assert main(args + ["--scheduler", "192.168.1.10:8786"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scheduler tcp://192.168.1.10:8786: a plain-TCP scheduler off this machine" in err[0]
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


def test_scheduler_option_takes_the_users_dask_tls_configuration():
    """A TLS scheduler started apart from the executor (as `dask scheduler --tls-*` would
    be), its client credentials given only through the Dask configuration: --scheduler
    connects with them and runs the items there."""
    import dask
    from distributed import LocalCluster
    from distributed.security import Security

    credentials = Security.temporary()
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", protocol="tls://",
                      security=credentials, dashboard_address="127.0.0.1:0") as cluster:
        config = {"distributed.comm.tls.ca-file": credentials.tls_ca_file,
                  "distributed.comm.tls.client.cert": credentials.tls_client_cert,
                  "distributed.comm.tls.client.key": credentials.tls_client_key}
        with dask.config.set(config):
            with Executor(scheduler=cluster.scheduler_address, announce=lambda line: None) as executor:
                assert [o.result for o in executor.map(cube, [2, 5])] == [8, 125]
