"""``cluster certs init`` and the secure zenoh settings (clusterspace/certs.py)."""

import datetime
import json
import os
import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from clusterspace import certs
from clusterspace.cli import main
from protocol.errors import ConfigError
from protocol.zenoh_link import make_config

ROBOTS = ["r1", "r2"]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("pki") / "certs")
    paths = certs.init_certs(folder, ROBOTS, days=30)
    return folder, paths


def load(folder, name):
    with open(certs.cert_path(folder, name), "rb") as fh:
        return x509.load_pem_x509_certificate(fh.read())


def cn(cert):
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def read(path):
    with open(path) as fh:
        return fh.read()


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_every_identity_gets_a_pair_signed_by_the_ca_with_its_name(site):
    folder, paths = site
    ca = load(folder, "ca")
    identities = [
        "router",
        "coordinator",
        "gateway",
        "r1",
        "r2",
        "watch",
        "fault",
        "record",
        "operator",
    ]
    for name in identities:
        cert = load(folder, name)
        assert cn(cert) == name
        cert.verify_directly_issued_by(ca)
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        expected = (
            ExtendedKeyUsageOID.SERVER_AUTH if name == "router" else ExtendedKeyUsageOID.CLIENT_AUTH
        )
        assert list(usage) == [expected]
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        days = (cert.not_valid_after_utc - cert.not_valid_before_utc).days
        assert 30 <= days <= 31
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert sorted(os.path.basename(p) for p in paths) == sorted(
        ["ca.pem", "ca.key", "identities.json"]
        + [n + ext for n in identities for ext in (".pem", ".key")]
    )


def test_the_router_certificate_names_its_hosts(site):
    folder, _ = site
    sans = (
        load(folder, "router").extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    )
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert sans.get_values_for_type(x509.DNSName) == ["localhost"]


def test_private_keys_are_0600_certificates_0644_the_folder_0700(site):
    folder, paths = site
    assert mode(folder) == 0o700
    for path in paths:
        assert mode(path) == (0o600 if path.endswith(".key") else 0o644), path


def test_the_manifest_lists_who_was_issued(site):
    folder, _ = site
    manifest = certs.load_manifest(folder)
    assert manifest["robots"] == ROBOTS
    assert manifest["tools"] == ["watch", "fault", "record", "operator"]
    assert manifest["router_hosts"] == ["127.0.0.1", "localhost"]


def test_existing_files_are_kept_unless_forced(tmp_path):
    folder = str(tmp_path / "c")
    certs.init_certs(folder, ["a"], tools=["watch"])
    before = read(certs.key_path(folder, "a"))
    with pytest.raises(ConfigError, match="--force"):
        certs.init_certs(folder, ["a"], tools=["watch"])
    assert read(certs.key_path(folder, "a")) == before
    os.chmod(certs.key_path(folder, "a"), 0o644)
    certs.init_certs(folder, ["a"], tools=["watch"], force=True)
    assert read(certs.key_path(folder, "a")) != before
    assert mode(certs.key_path(folder, "a")) == 0o600


@pytest.mark.parametrize(
    "robots,tools,named",
    [
        ("", "watch", "at least one"),
        ("r1,r1", "watch", "unique"),
        ("r1", "r1", "unique"),
        ("r1,router", "watch", "reserved"),
        ("r1", "ca", "reserved"),
        ("r/1", "watch", "invalid robot id"),
        ("r1", "wat*ch", "invalid tool name"),
    ],
)
def test_bad_identities_are_config_errors_before_anything_is_written(
    tmp_path, robots, tools, named
):
    with pytest.raises(ConfigError, match=named):
        certs.init_certs(str(tmp_path / "c"), robots, tools)
    assert not (tmp_path / "c").exists()


def test_bad_days_and_hosts_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="--days"):
        certs.init_certs(str(tmp_path / "c"), "r1", days=0)
    with pytest.raises(ConfigError, match="--router-host"):
        certs.init_certs(str(tmp_path / "c"), "r1", router_hosts="")


def test_client_settings_are_mutual_tls_with_the_identity_s_own_pair(site):
    folder, _ = site
    extra = certs.client_tls_settings(folder, "r1")
    assert extra["transport/link/tls/connect_certificate"] == os.path.abspath(
        certs.cert_path(folder, "r1")
    )
    assert extra["transport/link/tls/connect_private_key"] == os.path.abspath(
        certs.key_path(folder, "r1")
    )
    assert extra["transport/link/tls/enable_mtls"] is True
    assert extra["transport/link/tls/verify_name_on_connect"] is True
    assert extra["transport/link/protocols"] == ["tls"]
    make_config("client", connect=["tls/127.0.0.1:7447"], extra=extra)  # zenoh accepts it
    with pytest.raises(ConfigError, match="nobody.pem is missing"):
        certs.client_tls_settings(folder, "nobody")


def test_zenoh_accepts_the_router_settings_with_a_default_deny_acl(site):
    folder, _ = site
    extra = certs.router_settings(folder, "demo")
    acl = extra["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert extra["transport/link/tls/enable_mtls"] is True
    make_config("router", listen=["tls/127.0.0.1:7447"], extra=extra)


def test_endpoints_must_be_tls_in_secure_mode():
    certs.check_tls_endpoints(["tls/127.0.0.1:7447"])
    with pytest.raises(ConfigError, match="tls/HOST:PORT"):
        certs.check_tls_endpoints(["tcp/127.0.0.1:7447"], "--router")
    assert certs.tls_endpoint("tcp/10.0.0.1:7447") == "tls/10.0.0.1:7447"
    assert certs.secure_router(None, "c", "tcp/127.0.0.1:7447") == "tls/127.0.0.1:7447"
    assert certs.secure_router(None, None, "tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"
    assert certs.secure_router("tls/h:1", "c", "tcp/127.0.0.1:7447") == "tls/h:1"
    assert certs.zenoh_security(None, "r1", "tcp/127.0.0.1:7447") is None


# ------------------------------------------------------------------ the ACL, evaluated


def _includes(rule, key):
    """True if key expression ``rule`` includes ``key`` (chunks, ``*`` and ``**``)."""
    if not rule:
        return not key
    head, rest = rule[0], rule[1:]
    if head == "**":
        return any(_includes(rest, key[i:]) for i in range(len(key) + 1))
    if not key or key[0] == "**":
        return False
    if head == "*" or head == key[0]:
        return _includes(rest, key[1:])
    return False


def allowed(acl, common_name, flow, message, key):
    """What the router decides for ``common_name`` (default deny, allow rules only)."""
    rules = dict((r["id"], r) for r in acl["rules"])
    subjects = [s["id"] for s in acl["subjects"] if common_name in s["cert_common_names"]]
    for policy in acl["policies"]:
        if not set(policy["subjects"]) & set(subjects):
            continue
        for rid in policy["rules"]:
            rule = rules[rid]
            if (
                flow in rule["flows"]
                and message in rule["messages"]
                and any(_includes(k.split("/"), key.split("/")) for k in rule["key_exprs"])
            ):
                return rule["permission"] == "allow"
    return acl["default_permission"] == "allow"


ACL = certs.acl_config("demo", ROBOTS)
K = "cs/demo/robot/%s/%s"


@pytest.mark.parametrize(
    "who,flow,message,key,ok",
    [
        # a robot: its own state/truth, info replies, token; its own cmd and fault only
        ("r1", "ingress", "put", K % ("r1", "state"), True),
        ("r1", "ingress", "put", K % ("r1", "truth"), True),
        ("r2", "ingress", "put", K % ("r1", "state"), False),
        ("r1", "ingress", "put", K % ("r1", "cmd"), False),
        ("r1", "ingress", "put", K % ("r2", "cmd"), False),
        ("r1", "ingress", "put", K % ("r1", "fault"), False),
        ("r1", "ingress", "put", "cs/demo/status", False),
        ("r1", "ingress", "declare_subscriber", K % ("r1", "cmd"), True),
        ("r1", "ingress", "declare_subscriber", K % ("r1", "fault"), True),
        ("r2", "ingress", "declare_subscriber", K % ("r1", "cmd"), False),
        ("r2", "ingress", "declare_subscriber", K % ("*", "cmd"), False),
        ("r2", "ingress", "declare_subscriber", K % ("*", "state"), False),
        ("r1", "egress", "put", K % ("r1", "cmd"), True),
        ("r1", "egress", "put", K % ("r2", "cmd"), False),
        ("r1", "egress", "put", K % ("r2", "state"), False),
        ("r1", "ingress", "declare_queryable", K % ("r1", "info"), True),
        ("r1", "ingress", "reply", K % ("r1", "info"), True),
        ("r2", "ingress", "reply", K % ("r1", "info"), False),
        ("r1", "egress", "query", K % ("r1", "info"), True),
        ("r1", "ingress", "liveliness_token", K % ("r1", "alive"), True),
        ("r2", "ingress", "liveliness_token", K % ("r1", "alive"), False),
        ("r1", "ingress", "liveliness_token", "cs/demo/coordinator/alive", False),
        ("r1", "ingress", "declare_liveliness_subscriber", "cs/demo/coordinator/alive", True),
        ("r1", "ingress", "put", "cs/other/robot/r1/state", False),
        # the coordinator: commands, status, states, info queries, presence
        ("coordinator", "ingress", "put", K % ("r1", "cmd"), True),
        ("coordinator", "ingress", "put", K % ("r2", "cmd"), True),
        ("coordinator", "ingress", "put", "cs/demo/status", True),
        ("coordinator", "ingress", "put", K % ("r1", "fault"), False),
        ("coordinator", "ingress", "put", K % ("r1", "state"), False),
        ("coordinator", "ingress", "declare_subscriber", K % ("*", "state"), True),
        ("coordinator", "ingress", "declare_subscriber", K % ("*", "cmd"), False),
        ("coordinator", "egress", "put", K % ("r2", "truth"), True),
        ("coordinator", "ingress", "query", K % ("r2", "info"), True),
        ("coordinator", "egress", "reply", K % ("r2", "info"), True),
        ("coordinator", "ingress", "liveliness_token", "cs/demo/coordinator/alive", True),
        ("coordinator", "ingress", "liveliness_token", K % ("r1", "alive"), False),
        ("coordinator", "ingress", "declare_liveliness_subscriber", K % ("*", "alive"), True),
        # tools: fault may publish faults; watch and record only read
        ("fault", "ingress", "put", K % ("r1", "fault"), True),
        ("fault", "ingress", "put", K % ("r1", "cmd"), False),
        ("fault", "ingress", "liveliness_query", K % ("*", "alive"), True),
        ("fault", "ingress", "query", K % ("r1", "info"), True),
        ("watch", "ingress", "put", K % ("r1", "fault"), False),
        ("watch", "ingress", "put", K % ("r1", "cmd"), False),
        ("watch", "ingress", "put", K % ("r1", "state"), False),
        ("watch", "ingress", "declare_subscriber", K % ("*", "state"), True),
        ("watch", "ingress", "declare_subscriber", "cs/demo/status", True),
        ("watch", "egress", "put", K % ("r1", "state"), True),
        ("watch", "ingress", "liveliness_token", K % ("r1", "alive"), False),
        ("watch", "ingress", "declare_queryable", K % ("r1", "info"), False),
        ("record", "ingress", "declare_subscriber", "cs/demo/**", True),
        ("record", "ingress", "put", "cs/demo/status", False),
        ("record", "ingress", "declare_subscriber", "cs/**", False),
        # formation requests: the coordinator serves them, fault and operator send them
        ("coordinator", "ingress", "declare_queryable", "cs/demo/formation", True),
        ("coordinator", "ingress", "reply", "cs/demo/formation", True),
        ("coordinator", "egress", "query", "cs/demo/formation", True),
        ("coordinator", "ingress", "query", "cs/demo/formation", False),
        ("operator", "ingress", "query", "cs/demo/formation", True),
        ("operator", "egress", "reply", "cs/demo/formation", True),
        ("operator", "ingress", "declare_queryable", "cs/demo/formation", False),
        ("operator", "ingress", "reply", "cs/demo/formation", False),
        ("operator", "ingress", "put", K % ("r1", "fault"), False),
        ("operator", "ingress", "put", K % ("r1", "cmd"), False),
        ("operator", "ingress", "declare_subscriber", "cs/demo/status", False),
        ("operator", "ingress", "query", K % ("r1", "info"), True),
        ("operator", "ingress", "query", "cs/other/formation", False),
        ("fault", "ingress", "query", "cs/demo/formation", True),
        ("fault", "egress", "reply", "cs/demo/formation", True),
        ("watch", "ingress", "query", "cs/demo/formation", False),
        ("record", "ingress", "query", "cs/demo/formation", False),
        ("r1", "ingress", "query", "cs/demo/formation", False),
        ("r1", "ingress", "declare_queryable", "cs/demo/formation", False),
        ("r1", "egress", "query", "cs/demo/formation", False),
        ("gateway", "ingress", "query", "cs/demo/formation", False),
        ("gateway", "ingress", "declare_queryable", "cs/demo/formation", False),
        ("mallory", "ingress", "query", "cs/demo/formation", False),
        # the gateway acts for every robot of the cluster, and only as a robot
        ("gateway", "ingress", "put", K % ("r1", "state"), True),
        ("gateway", "ingress", "put", K % ("r2", "state"), True),
        ("gateway", "ingress", "liveliness_token", K % ("r2", "alive"), True),
        ("gateway", "ingress", "put", K % ("r1", "cmd"), False),
        ("gateway", "ingress", "put", K % ("r3", "state"), False),
        # nobody else: a certificate name the ACL does not know can do nothing
        ("mallory", "ingress", "put", K % ("r1", "state"), False),
        ("mallory", "ingress", "declare_subscriber", "cs/demo/**", False),
        ("mallory", "egress", "put", K % ("r1", "cmd"), False),
    ],
)
def test_the_acl_grants_exactly_the_table(who, flow, message, key, ok):
    assert allowed(ACL, who, flow, message, key) is ok


def test_the_acl_has_one_subject_and_policy_per_identity():
    assert [s["cert_common_names"] for s in ACL["subjects"]] == [
        ["coordinator"],
        ["gateway"],
        ["r1"],
        ["r2"],
        ["watch"],
        ["fault"],
        ["record"],
        ["operator"],
    ]
    assert len(ACL["policies"]) == len(ACL["subjects"])
    assert len({r["id"] for r in ACL["rules"]}) == len(ACL["rules"])
    assert all(r["permission"] == "allow" for r in ACL["rules"])
    table = certs.acl_table("demo", ROBOTS)
    assert any(line.split()[:3] == ["r1", "ingress", "put"] for line in table)


def test_up_makes_certificates_once_and_then_reuses_them(tmp_path):
    folder = str(tmp_path / "up")
    notes = []
    assert certs.prepare_up_certs(
        folder, ["r1", "r2"], "tls/127.0.0.2:7000", notes.append
    ) == os.path.abspath(folder)
    assert len(notes) == 1
    assert certs.load_manifest(folder)["router_hosts"] == ["127.0.0.1", "localhost", "127.0.0.2"]
    certs.prepare_up_certs(folder, ["r1"], "tls/127.0.0.2:7000", notes.append)
    assert len(notes) == 1
    with pytest.raises(ConfigError, match="no certificate for robot"):
        certs.prepare_up_certs(folder, ["r1", "r3"], "tls/127.0.0.2:7000", notes.append)
    with pytest.raises(ConfigError, match="tls/HOST:PORT"):
        certs.prepare_up_certs(folder, ["r1"], "tcp/127.0.0.1:7000", notes.append)


def test_cli_certs_init_and_acl(tmp_path, capsys):
    folder = str(tmp_path / "c")
    assert (
        main(
            [
                "certs",
                "init",
                folder,
                "--robots",
                "a,b",
                "--tools",
                "watch",
                "--router-host",
                "10.0.0.5,router.lan",
                "--days",
                "10",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "wrote %s" % certs.cert_path(folder, "a") in out
    assert json.loads(read(os.path.join(folder, "identities.json")))["tools"] == ["watch"]
    assert main(["certs", "init", folder, "--robots", "a,b"]) == 2  # exists: refused
    assert "--force" in capsys.readouterr().err
    assert main(["certs", "acl", folder, "--cluster", "site"]) == 0
    assert "cs/site/robot/a/state" in capsys.readouterr().out
    assert main(["certs", "acl", folder, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["default_permission"] == "deny"
    not_after = datetime.datetime.now(datetime.timezone.utc) + datetime.timedelta(days=10)
    assert abs((load(folder, "a").not_valid_after_utc - not_after).total_seconds()) < 600


def test_up_needs_the_fault_identity_only_when_it_sends_faults(tmp_path):
    folder = str(tmp_path / "c")
    certs.init_certs(folder, ["r1", "r2"], tools=["watch"])
    certs.prepare_up_certs(folder, ["r1", "r2"], "tls/127.0.0.1:7000", print)
    with pytest.raises(ConfigError, match="fault.pem is missing"):
        certs.prepare_up_certs(folder, ["r1", "r2"], "tls/127.0.0.1:7000", print, faults=True)


@pytest.mark.parametrize(
    "argv",
    [
        ["router", "--listen", "tcp/127.0.0.1:7447"],
        ["agent", "--robot-id", "r1", "--router", "tcp/127.0.0.1:7447"],
        ["coordinator", "--router", "tcp/127.0.0.1:7447"],
        ["gateway", "--router", "tcp/127.0.0.1:7447", "--listen", "udp://127.0.0.1:1"],
        ["watch", "--router", "tcp/127.0.0.1:7447", "--once"],
        ["fault", "show", "--router", "tcp/127.0.0.1:7447"],
        ["record", "x.mcap", "--router", "tcp/127.0.0.1:7447"],
    ],
)
def test_with_certs_a_tcp_endpoint_is_refused_before_connecting(site, tmp_path, capsys, argv):
    folder, _ = site
    keys_dir = tmp_path / "keys"
    keys_dir.mkdir()
    (keys_dir / "r1.key").write_text("00" * 32 + "\n")
    argv = argv + ["--certs", folder] + (["--keys", str(keys_dir)] if argv[0] == "gateway" else [])
    assert main(argv) == 2
    assert "tls/HOST:PORT" in capsys.readouterr().err
