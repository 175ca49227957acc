"""The embedded Dask cluster runs only the campaign's own code (issue 24). Before, its scheduler listened
on plain TCP on 127.0.0.1 and any local process's ``Client(address).run(f)`` ran f in the workers.

Real LocalCluster with real worker processes, as `tedhr campaign` makes it; real clients that try."""

from __future__ import annotations

import argparse
import socket
import ssl

import pytest
from distributed.security import Security

from tedhr_fmu.orchestrator.cluster import ClusterError, client as _client, scheduler_option, scheduler_security


@pytest.fixture(scope="module")
def embedded():
    client, cluster = _client(1, None)
    try:
        yield client, cluster
    finally:
        client.close()
        cluster.close()


def test_the_embedded_cluster_speaks_tls_and_runs_its_own_work(embedded):
    client, cluster = embedded
    assert cluster.scheduler_address.startswith("tls://127.0.0.1:")
    assert client.submit(sum, [1, 2, 3]).result(timeout=60) == 6


def _handshake(address: str, context: ssl.SSLContext | None) -> bool:
    """Whether a TLS handshake with the scheduler at ``address`` completes under ``context`` (None: a plain
    TCP client speaking distributed's protocol, which the TLS listener must not take)."""
    host, port = address.split("://", 1)[1].rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=10) as raw:
        if context is None:
            raw.sendall(b"\x00" * 64)  # not a TLS ClientHello
            try:
                return raw.recv(1) != b""
            except OSError:
                return False
        try:
            with context.wrap_socket(raw, server_hostname=None) as tls:
                tls.sendall(b"\x00")  # TLS 1.3 reports a refused client certificate on first use
                tls.settimeout(10)
                try:
                    tls.recv(1)
                except (socket.timeout, TimeoutError):
                    pass  # the server is waiting for the protocol: the handshake completed
                return True
        except (ssl.SSLError, ConnectionError):
            return False


def test_a_client_without_its_credentials_cannot_connect(embedded):
    """Checked at the TLS layer itself (distributed's Client would fail the same way, but its own loop
    start-up makes a poor witness): the cluster's credentials complete the handshake; credentials it never
    issued, a client without a certificate and plain TCP do not."""
    client, cluster = embedded
    own = cluster.security.get_connection_args("client")["ssl_context"]
    other = Security.temporary().get_connection_args("client")["ssl_context"]
    anonymous = ssl.create_default_context()
    anonymous.check_hostname, anonymous.verify_mode = False, ssl.CERT_NONE
    assert _handshake(cluster.scheduler_address, own)
    assert not _handshake(cluster.scheduler_address, other)
    assert not _handshake(cluster.scheduler_address, anonymous)
    assert not _handshake(cluster.scheduler_address, None)
    assert client.submit(sum, [1, 2]).result(timeout=60) == 3  # the cluster still works


def test_scheduler_security_file_is_checked(tmp_path):
    with pytest.raises(ClusterError, match="give tls_ca_file, tls_client_cert, tls_client_key"):
        (tmp_path / "s.toml").write_text('tls_ca_file = "ca.pem"\n')
        scheduler_security(tmp_path / "s.toml")
    with pytest.raises(ClusterError, match="is no file"):
        (tmp_path / "s.toml").write_text('tls_ca_file = "a"\ntls_client_cert = "b"\ntls_client_key = "c"\n')
        scheduler_security(tmp_path / "s.toml")
    with pytest.raises(ClusterError, match="belongs to --scheduler"):
        scheduler_option(argparse.Namespace(scheduler=None, scheduler_security=str(tmp_path / "s.toml")))
    assert scheduler_option(argparse.Namespace(scheduler=None, scheduler_security=None)) is None
    assert scheduler_option(argparse.Namespace(scheduler="tls://h:1", scheduler_security="s.toml")) == ("tls://h:1", "s.toml")


def test_no_page_of_the_embedded_cluster_is_served_over_plain_http(embedded):
    """distributed starts a plain-HTTP server beside the scheduler and each worker whatever the dashboard
    setting; with its default routes any local user read the workers, their logs and call stacks there
    (GET /health answered "ok", /info/main/workers.html listed the workers). The embedded cluster serves
    no route on them."""
    import urllib.error
    import urllib.request

    client, _ = embedded
    info = client.scheduler_info()
    ports = [info["services"]["dashboard"]] + [w["services"]["dashboard"] for w in info["workers"].values()]
    assert len(ports) == 2
    for port in ports:
        for path in ("/health", "/info/main/workers.html", "/json/counts.json", "/metrics", "/statics/"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10)
            assert e.value.code == 404, (port, path)
