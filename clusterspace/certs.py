"""Certificates and secure zenoh settings: ``cluster certs init`` and ``--certs DIR``.

One folder holds a site's public-key infrastructure (``cluster certs init DIR``)::

    ca.pem ca.key              the certificate authority (keep ca.key offline)
    router.pem router.key      the router: SANs = the router's host names / addresses
    coordinator.pem/.key       CN coordinator
    gateway.pem/.key           CN gateway (speaks for the UDP robots)
    <robot>.pem/.key           CN = robot id, one per robot
    <tool>.pem/.key            CN = tool name (watch, fault, record, operator, ...)
    identities.json            who was issued a certificate: robots, tools, router hosts

A process started with ``--certs DIR`` uses ``ca.pem`` and the pair of its own identity
(its role: ``router``, ``coordinator``, ``gateway``, the agent's robot id, the tool's
name).  Clients then speak TLS with mutual authentication to the router; the router
checks every client certificate against ``ca.pem`` and enforces a zenoh access-control
list (default deny) built by :func:`acl_config` from ``identities.json``: the one place
that says who may do what (docs/security.md has the table).

Everything here except :func:`init_certs` is plain data building, testable without zenoh.
"""

import datetime
import ipaddress
import json
import os

from protocol import keys
from protocol.errors import ConfigError

#: identities that are not robots and not tools
ROUTER, COORDINATOR, GATEWAY = "router", "coordinator", "gateway"
#: tools issued by default, the one tool allowed to publish ``fault``, and the operator
#: identity (``cluster formation``'s)
DEFAULT_TOOLS = ("watch", "fault", "record", "operator")
FAULT_TOOL = "fault"
OPERATOR_TOOL = "operator"
#: the tools that may send formation requests (query ``cs/<cluster>/formation``)
OPERATOR_TOOLS = (FAULT_TOOL, OPERATOR_TOOL)
DEFAULT_ROUTER_HOSTS = ("127.0.0.1", "localhost")
DEFAULT_DAYS = 365
MANIFEST = "identities.json"
CA = "ca"
_RESERVED = frozenset((CA, ROUTER, COORDINATOR, GATEWAY))

# ACL message kinds (zenoh 1.x ``access_control`` vocabulary)
PUT, DECLARE_SUBSCRIBER, QUERY, DECLARE_QUERYABLE, REPLY = (
    "put",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
)
LIVELINESS_TOKEN, DECLARE_LIVELINESS_SUBSCRIBER, LIVELINESS_QUERY = (
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
#: declarations the router may tell a client about (names of subscribers, queryables and
#: tokens matching what the client itself asked for - never data)
DECLARATIONS = (
    DECLARE_SUBSCRIBER,
    DECLARE_QUERYABLE,
    LIVELINESS_TOKEN,
    DECLARE_LIVELINESS_SUBSCRIBER,
)
INGRESS, EGRESS = "ingress", "egress"


# --------------------------------------------------------------------------- files


def cert_path(certs_dir, identity):
    """``DIR/<identity>.pem``."""
    return os.path.join(certs_dir, identity + ".pem")


def key_path(certs_dir, identity):
    """``DIR/<identity>.key``."""
    return os.path.join(certs_dir, identity + ".key")


def _check_identity(name, what):
    try:
        keys.validate_id(name, what)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    return name


def _split(value):
    """``"a,b"`` or an iterable -> list of non-empty stripped strings."""
    if isinstance(value, str):
        value = value.split(",")
    return [v.strip() for v in value if v.strip()]


def plan_identities(robots, tools=DEFAULT_TOOLS):
    """Validate and return ``(robots, tools)`` as lists (ConfigError when invalid).

    Robot ids and tool names match ``[A-Za-z0-9_-]{1,32}``, are unique across both lists
    and are none of ``ca``, ``router``, ``coordinator``, ``gateway``.
    """
    robots = [_check_identity(r, "robot id") for r in _split(robots)]
    tools = [_check_identity(t, "tool name") for t in _split(tools)]
    if not robots:
        raise ConfigError("--robots: name at least one robot id")
    names = robots + tools
    if len(set(names)) != len(names):
        raise ConfigError("robot ids and tool names must be unique, got %s" % ",".join(names))
    clash = sorted(set(names) & _RESERVED)
    if clash:
        raise ConfigError(
            "%s: reserved identity name(s) (%s)" % (",".join(clash), ", ".join(sorted(_RESERVED)))
        )
    return robots, tools


def _write(path, data, mode, force):
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, mode)
    except FileExistsError as exc:
        raise ConfigError("%s exists (use --force to replace it)" % path) from exc
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)
    os.chmod(path, mode)  # also when the file existed, and whatever the umask


def init_certs(
    certs_dir,
    robots,
    tools=DEFAULT_TOOLS,
    router_hosts=DEFAULT_ROUTER_HOSTS,
    days=DEFAULT_DAYS,
    force=False,
    now=None,
):
    """Create a CA and one certificate per identity in ``certs_dir``; return the paths.

    ``robots`` and ``tools`` are lists (or ``"a,b"`` strings) of identity names;
    ``router_hosts`` the DNS names and IP addresses clients use to reach the router (its
    certificate's subject alternative names); ``days`` the validity; ``now`` a UTC
    datetime (default: the current time).  Keys are ECDSA P-256 (PKCS#8 PEM, mode 0600),
    certificates PEM (0644), the folder 0700.  Nothing is written unless every file can
    be: existing files raise ConfigError unless ``force``.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    robots, tools = plan_identities(robots, tools)
    hosts = _split(router_hosts)
    if not hosts:
        raise ConfigError("--router-host: name at least one host name or address")
    if not (isinstance(days, int) and 1 <= days <= 36500):
        raise ConfigError("--days: must be a whole number of days in 1..36500, got %r" % (days,))
    sans = []
    for host in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            try:
                sans.append(x509.DNSName(host))
            except ValueError as exc:
                raise ConfigError(
                    "--router-host: %r is not a host name or address (%s)" % (host, exc)
                ) from exc
    clients = [COORDINATOR, GATEWAY] + robots + tools
    names = [CA, ROUTER] + clients
    paths = [p for n in names for p in (cert_path(certs_dir, n), key_path(certs_dir, n))]
    paths.append(os.path.join(certs_dir, MANIFEST))
    existing = [p for p in paths if os.path.exists(p)]
    if existing and not force:
        raise ConfigError("file(s) exist: %s (use --force to replace them)" % ", ".join(existing))
    try:
        os.makedirs(certs_dir, mode=0o700, exist_ok=True)
        os.chmod(certs_dir, 0o700)
    except OSError as exc:
        raise ConfigError("cannot create the certificate folder %s: %s" % (certs_dir, exc)) from exc

    now = now or datetime.datetime.now(datetime.timezone.utc)
    not_before = now - datetime.timedelta(minutes=5)  # tolerate small clock skew
    not_after = now + datetime.timedelta(days=days)

    def new_key():
        return ec.generate_private_key(ec.SECP256R1())

    def key_pem(key):
        return key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )

    def name(cn):
        return x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "clusterspace"),
                x509.NameAttribute(NameOID.COMMON_NAME, cn),
            ]
        )

    ca_key = new_key()
    ca_name = name("clusterspace CA")
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value

    def leaf(cn, server):
        key = new_key()
        usage = [ExtendedKeyUsageOID.SERVER_AUTH] if server else [ExtendedKeyUsageOID.CLIENT_AUTH]
        builder = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(not_before)
            .not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    key_cert_sign=False,
                    crl_sign=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
            .add_extension(
                x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski),
                critical=False,
            )
        )
        if server:
            builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        return key, builder.sign(ca_key, hashes.SHA256())

    pairs = [(CA, ca_key, ca_cert), (ROUTER,) + leaf(ROUTER, True)]
    pairs += [(n,) + leaf(n, False) for n in clients]
    written = []
    for ident, key, cert in pairs:
        _write(key_path(certs_dir, ident), key_pem(key), 0o600, force)
        _write(
            cert_path(certs_dir, ident), cert.public_bytes(serialization.Encoding.PEM), 0o644, force
        )
        written += [cert_path(certs_dir, ident), key_path(certs_dir, ident)]
    manifest = {
        "robots": robots,
        "tools": tools,
        "router_hosts": hosts,
        "not_after": not_after.strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    _write(
        os.path.join(certs_dir, MANIFEST),
        (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode(),
        0o644,
        force,
    )
    written.append(os.path.join(certs_dir, MANIFEST))
    return written


def load_manifest(certs_dir):
    """``{"robots": [...], "tools": [...], "router_hosts": [...]}`` of ``certs_dir``.

    Raises ConfigError when the file is missing or invalid.
    """
    path = os.path.join(certs_dir, MANIFEST)
    try:
        with open(path) as handle:
            data = json.load(handle)
        robots, tools = plan_identities(data["robots"], data.get("tools", ()))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            "cannot read %s (made by `cluster certs init`): %s" % (path, exc)
        ) from exc
    return {"robots": robots, "tools": tools, "router_hosts": list(data.get("router_hosts", ()))}


def _need(path):
    if not os.path.isfile(path):
        raise ConfigError("%s is missing (cluster certs init ...)" % path)
    return os.path.abspath(path)


# --------------------------------------------------------------------------- zenoh settings


def client_tls_settings(certs_dir, identity):
    """``make_config`` ``extra`` settings of a client that authenticates as ``identity``.

    TLS to the router with this identity's certificate and key (mutual TLS), the router's
    certificate checked against ``ca.pem`` and its name against the endpoint's host, and
    only the ``tls`` protocol allowed.  Raises ConfigError when a file is missing.
    """
    _check_identity(identity, "identity")
    return {
        "transport/link/protocols": ["tls"],
        "transport/link/tls/root_ca_certificate": _need(cert_path(certs_dir, CA)),
        "transport/link/tls/connect_certificate": _need(cert_path(certs_dir, identity)),
        "transport/link/tls/connect_private_key": _need(key_path(certs_dir, identity)),
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/verify_name_on_connect": True,
        "transport/link/tls/close_link_on_expiration": True,
    }


def zenoh_security(certs_dir, identity, router, option="--router"):
    """``zenoh_extra`` of a client called ``identity``: None without ``certs_dir``, else
    :func:`client_tls_settings`; then ``router`` must be ``tls/...`` (ConfigError naming
    ``option``)."""
    if not certs_dir:
        return None
    check_tls_endpoints([router], option)
    return client_tls_settings(certs_dir, identity)


def secure_router(router, certs_dir, default):
    """The endpoint a client uses: ``router``, or when it is None ``default`` - turned into
    ``tls/...`` when ``certs_dir`` is set (:data:`protocol.defaults.ROUTER` becomes
    :data:`protocol.defaults.SECURE_ROUTER`)."""
    if router:
        return router
    return tls_endpoint(default) if certs_dir else default


def router_settings(certs_dir, cluster):
    """``make_config`` ``extra`` settings of the secure router of ``cluster``.

    TLS listening with ``router.pem``/``router.key``, client certificates required and
    checked against ``ca.pem``, only ``tls`` links, and the access-control list of
    :func:`acl_config` for the identities in ``identities.json``.  ConfigError when a
    file is missing.
    """
    manifest = load_manifest(certs_dir)
    return {
        "transport/link/protocols": ["tls"],
        "transport/link/tls/root_ca_certificate": _need(cert_path(certs_dir, CA)),
        "transport/link/tls/listen_certificate": _need(cert_path(certs_dir, ROUTER)),
        "transport/link/tls/listen_private_key": _need(key_path(certs_dir, ROUTER)),
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/close_link_on_expiration": True,
        "access_control": acl_config(cluster, manifest["robots"], manifest["tools"]),
    }


def check_tls_endpoints(endpoints, option="--router"):
    """Raise ConfigError unless every endpoint is ``tls/HOST:PORT`` (secure mode)."""
    for ep in endpoints:
        if not ep.startswith("tls/"):
            raise ConfigError(
                "%s %s: with --certs every endpoint must be tls/HOST:PORT" % (option, ep)
            )


def tls_endpoint(endpoint):
    """``tcp/HOST:PORT`` -> ``tls/HOST:PORT`` (other endpoints unchanged)."""
    return "tls/" + endpoint[4:] if endpoint.startswith("tcp/") else endpoint


def prepare_up_certs(certs_dir, robot_ids, router, print_fn=print, faults=False):
    """The certificate folder for ``cluster up --secure``; returns its absolute path.

    A folder without ``ca.pem`` gets a fresh CA and certificates for ``robot_ids``, the
    default tools and the host of ``router`` (``tls/HOST:PORT``); an existing one must
    hold the router, the coordinator, ``watch`` (the status monitor), every robot of the
    run and, when the run sends ``faults``, the ``fault`` tool (ConfigError otherwise).
    """
    check_tls_endpoints([router])
    if not os.path.exists(cert_path(certs_dir, CA)):
        host = router[4:].rpartition(":")[0].strip("[]")
        hosts = list(DEFAULT_ROUTER_HOSTS) + ([host] if host not in DEFAULT_ROUTER_HOSTS else [])
        init_certs(certs_dir, robot_ids, DEFAULT_TOOLS, hosts)
        print_fn("note: made a CA and certificates in %s (cluster certs init)" % certs_dir)
    manifest = load_manifest(certs_dir)
    missing = [r for r in robot_ids if r not in manifest["robots"]]
    if missing:
        raise ConfigError(
            "%s has no certificate for robot(s) %s (issued: %s)"
            % (certs_dir, ",".join(missing), ",".join(manifest["robots"]))
        )
    for ident in (
        [ROUTER, COORDINATOR, "watch"] + ([FAULT_TOOL] if faults else []) + list(robot_ids)
    ):
        _need(cert_path(certs_dir, ident))
        _need(key_path(certs_dir, ident))
    return os.path.abspath(certs_dir)


def _robot(cluster, robot_id, channel):
    return keys.robot_key(cluster, robot_id, channel)


def _all_robots(cluster, channel):
    return keys.robot_wildcard(cluster, channel)


def permissions(cluster, role, robots=()):
    """What ``role`` may do on the router of ``cluster``: a list of grants.

    ``role`` is ``coordinator``, ``gateway``, ``fault`` (the fault tool), ``operator``
    (formation requests), any other tool name (read-only: watch, record, ...) or
    ``("robot", id)``; ``robots`` the cluster's
    robot ids (the gateway's).  Each grant is ``(flow, messages, key_exprs)``: ``ingress``
    is what the client sends to the router, ``egress`` what the router delivers to it.
    Anything not granted is denied.
    """
    prefix = keys.cluster_prefix(cluster)
    status = keys.status_key(cluster)
    coordinator_alive = keys.coordinator_alive_key(cluster)
    formation = keys.formation_key(cluster)
    # the router may name the declarations it knows in the cluster (never data)
    grants = [(EGRESS, DECLARATIONS, (prefix + "/**",))]
    if isinstance(role, tuple):
        _, robot_id = role
        ids = [robot_id]
    elif role == GATEWAY:
        ids = list(robots)
    else:
        ids = []
    for rid in ids:  # a robot, or the gateway for each of its robots
        grants += [
            (INGRESS, (PUT,), (_robot(cluster, rid, "state"), _robot(cluster, rid, "truth"))),
            (
                INGRESS,
                (DECLARE_SUBSCRIBER,),
                (_robot(cluster, rid, "cmd"), _robot(cluster, rid, "fault")),
            ),
            (EGRESS, (PUT,), (_robot(cluster, rid, "cmd"), _robot(cluster, rid, "fault"))),
            (INGRESS, (DECLARE_QUERYABLE, REPLY), (_robot(cluster, rid, "info"),)),
            (EGRESS, (QUERY,), (_robot(cluster, rid, "info"),)),
            (INGRESS, (LIVELINESS_TOKEN,), (_robot(cluster, rid, "alive"),)),
        ]
    if ids:
        grants += [
            (INGRESS, (DECLARE_LIVELINESS_SUBSCRIBER, LIVELINESS_QUERY), (coordinator_alive,)),
            (EGRESS, (LIVELINESS_TOKEN,), (coordinator_alive,)),
        ]
        return grants
    if role == COORDINATOR:
        return grants + [
            (INGRESS, (PUT,), (_all_robots(cluster, "cmd"), status)),
            (
                INGRESS,
                (DECLARE_SUBSCRIBER,),
                (_all_robots(cluster, "state"), _all_robots(cluster, "truth")),
            ),
            (EGRESS, (PUT,), (_all_robots(cluster, "state"), _all_robots(cluster, "truth"))),
            (INGRESS, (QUERY,), (_all_robots(cluster, "info"),)),
            (EGRESS, (REPLY,), (_all_robots(cluster, "info"),)),
            (INGRESS, (DECLARE_QUERYABLE, REPLY), (formation,)),
            (EGRESS, (QUERY,), (formation,)),
            (INGRESS, (LIVELINESS_TOKEN,), (coordinator_alive,)),
            (
                INGRESS,
                (DECLARE_LIVELINESS_SUBSCRIBER, LIVELINESS_QUERY),
                (_all_robots(cluster, "alive"),),
            ),
        ]
    # tools: see the cluster (presence, info); fault also publishes fault frames; fault
    # and operator send formation requests
    grants += [
        (INGRESS, (QUERY,), (_all_robots(cluster, "info"),)),
        (EGRESS, (REPLY,), (_all_robots(cluster, "info"),)),
        (
            INGRESS,
            (DECLARE_LIVELINESS_SUBSCRIBER, LIVELINESS_QUERY),
            (_all_robots(cluster, "alive"), coordinator_alive),
        ),
    ]
    if role in OPERATOR_TOOLS:
        grants += [(INGRESS, (QUERY,), (formation,)), (EGRESS, (REPLY,), (formation,))]
    if role == FAULT_TOOL:
        return grants + [(INGRESS, (PUT,), (_all_robots(cluster, "fault"),))]
    if role == OPERATOR_TOOL:
        return grants
    return grants + [  # watch, record and any other tool: read only
        (INGRESS, (DECLARE_SUBSCRIBER,), (prefix + "/**",)),
        (EGRESS, (PUT,), (prefix + "/**",)),
    ]


def acl_config(cluster, robots, tools=DEFAULT_TOOLS):
    """The router's ``access_control`` section for ``cluster`` (a JSON-able dict).

    One subject per identity (matched by its certificate's common name), one rule per
    grant of :func:`permissions`, one policy tying them; ``default_permission`` deny, so a
    client without a matching certificate can do nothing at all.
    """
    robots, tools = plan_identities(robots, tools)
    roles = [(COORDINATOR, COORDINATOR), (GATEWAY, GATEWAY)]
    roles += [(rid, ("robot", rid)) for rid in robots] + [(t, t) for t in tools]
    rules, subjects, policies = [], [], []
    for cn, role in roles:
        subjects.append({"id": "cn-" + cn, "cert_common_names": [cn]})
        ids = []
        for i, (flow, messages, key_exprs) in enumerate(permissions(cluster, role, robots)):
            rule_id = "%s-%d" % (cn, i)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": list(messages),
                    "key_exprs": list(key_exprs),
                }
            )
            ids.append(rule_id)
        policies.append({"id": "policy-" + cn, "rules": ids, "subjects": ["cn-" + cn]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def acl_table(cluster, robots, tools=DEFAULT_TOOLS):
    """The ACL as text lines ``identity  flow  messages  key_exprs`` (docs, ``certs show``)."""
    cfg = acl_config(cluster, robots, tools)
    by_id = dict((r["id"], r) for r in cfg["rules"])
    lines = []
    for policy in cfg["policies"]:
        cn = policy["subjects"][0][3:]
        for rid in policy["rules"]:
            rule = by_id[rid]
            lines.append(
                "%-12s %-8s %-45s %s"
                % (cn, rule["flows"][0], ",".join(rule["messages"]), " ".join(rule["key_exprs"]))
            )
    return lines
