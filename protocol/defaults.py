"""The defaults every process and tool of a cluster agrees on, written once.

A router listens on :data:`ROUTER` unless told otherwise, and every agent, coordinator
and tool connects there; with certificates (``--certs``, ``--secure``) the endpoint is
:data:`SECURE_ROUTER` instead.  Keys are prefixed ``cs/<cluster>/`` with
:data:`CLUSTER` as the cluster name when none is given.

Brick-side module: Python 3.5 compatible, standard library only.
"""

__all__ = ["ROUTER", "SECURE_ROUTER", "CLUSTER"]

#: zenoh router endpoint (plain TCP on loopback) that routers listen on and every
#: agent, coordinator and tool connects to by default
ROUTER = "tcp/127.0.0.1:7447"

#: the same endpoint over TLS: the default of a secure cluster (mutual TLS, router ACL)
SECURE_ROUTER = "tls/127.0.0.1:7447"

#: cluster name used when none is given: the key prefix ``cs/demo/...``
CLUSTER = "demo"
