"""Long-running services behind the CLI: router, coordinator and agent processes.

This is the only layer that chooses implementations (zenoh link, backend,
controller, reference) and installs signal handlers; everything below it is
constructed from typed configs.
"""

import gc
import logging
import math
import os
import time

from agents.main import build_brick_hardware, build_udp_link
from agents.main import run as run_agent_loop
from clusterspace.certs import COORDINATOR, check_tls_endpoints, router_settings, zenoh_security
from coordinator.cluster import make_cluster_for
from coordinator.config import parse_inline_gains, pd_alias_gains
from coordinator.controllers import make_controller
from coordinator.realtime import run_realtime as run_coordinator_realtime
from coordinator.reference import ConstantReference, LineReference
from coordinator.runtime import CoordinatorRuntime
from coordinator.world import World, load_world_file
from protocol import defaults
from protocol.errors import ConfigError
from protocol.messages import wall_clock_seq
from protocol.zenoh_link import (
    ConnectCancelled,
    ZenohAgentLink,
    ZenohCoordinatorLink,
    make_config,
    open_session,
)
from sim.backend import SimBackend
from sim.plant import PlantParams, RobotPlant
from sim.scenario import load_plant_file

log = logging.getLogger(__name__)

#: ``CLUSTERSPACE_WAKE=0`` in the environment: no wake-ups, the loops are strictly
#: periodic (the behaviour before event-driven scheduling; benchmarks compare the two)
WAKE_ENV = "CLUSTERSPACE_WAKE"


def settle_heap():
    """Collect, then freeze the heap (:func:`gc.freeze`) before a real-time loop starts:
    the modules, zenoh bindings and configs of start-up move to the permanent
    generation, so the collections the loop's allocations trigger no longer walk them
    (measured: single pauses of 1-4 ms in the agents and coordinator otherwise, each a
    loop-latency tail sample when it hits between a state and its command)."""
    gc.collect()
    gc.freeze()


def wake_enabled():
    """Event-driven real-time loops (``wait_frames`` on the zenoh links) unless
    ``CLUSTERSPACE_WAKE=0``."""
    return os.environ.get(WAKE_ENV, "1").strip() not in ("0", "false", "no", "off")


#: a router's ``connect/timeout_ms``: -1, it retries its peer routers forever (one that is
#: down at start is connected once it listens; zenoh.open does not wait for it)
ROUTER_CONNECT_TIMEOUT_MS = -1

#: first wait before a router retries a peer router it could not reach or lost, ms
ROUTER_RETRY_PERIOD_INIT_MS = 100

#: longest wait between two retries of a peer router, ms (the wait grows by
#: :data:`ROUTER_RETRY_INCREASE_FACTOR` per failed try up to this): a peer router that
#: comes back is connected at most this long after it listens, plus one connect
ROUTER_RETRY_PERIOD_MAX_MS = 300

#: growth of the wait between two failed tries (dimensionless)
ROUTER_RETRY_INCREASE_FACTOR = 1.5


def router_connect_settings():
    """``make_config`` ``extra`` settings of a router that connects to peer routers:
    retry forever (:data:`ROUTER_CONNECT_TIMEOUT_MS`), never exit on a failed connect,
    and retry every :data:`ROUTER_RETRY_PERIOD_INIT_MS` ms growing to
    :data:`ROUTER_RETRY_PERIOD_MAX_MS` ms.  Zenoh applies the same retry to a peer router
    that was connected and went away.  Returns a dict of zenoh config paths to values."""
    return {
        "connect/timeout_ms": ROUTER_CONNECT_TIMEOUT_MS,
        "connect/exit_on_failure": False,
        "connect/retry": {
            "period_init_ms": ROUTER_RETRY_PERIOD_INIT_MS,
            "period_max_ms": ROUTER_RETRY_PERIOD_MAX_MS,
            "period_increase_factor": ROUTER_RETRY_INCREASE_FACTOR,
        },
    }


def run_router(listen, stop, certs=None, cluster=defaults.CLUSTER, connect=()):
    """Run a zenoh router listening on ``listen`` (list of endpoints) until ``stop()``.

    ``connect`` endpoints of other routers this one connects to (router to router: the
    clients of both see each other's publications); each is retried forever, also after
    it went away (:func:`router_connect_settings`).  ``certs`` a folder from ``cluster
    certs init`` (None: plain, open router): then every endpoint must be ``tls/...``,
    clients must present a certificate of that CA, and the access-control list of
    :func:`clusterspace.certs.acl_config` for ``cluster`` applies; ``connect`` must then
    be empty (ConfigError: the ACL has no rule for a peer router's identity).
    """
    extra = {}
    if certs:
        check_tls_endpoints(listen, "--listen")
        if connect:
            raise ConfigError(
                "--connect with --certs: router-to-router links are not supported in secure "
                "mode (the access-control list has no rule for a peer router); run one "
                "secure router"
            )
        extra.update(router_settings(certs, cluster))
    if connect:
        extra.update(router_connect_settings())
    session = open_session(
        make_config("router", connect=list(connect), listen=listen, extra=extra or None)
    )
    log.info(
        "zenoh router listening on %s%s%s",
        ", ".join(listen),
        "; connecting to %s (retried forever)" % ", ".join(connect) if connect else "",
        " (mutual TLS, ACL of cluster %s from %s)" % (cluster, certs) if certs else "",
    )
    try:
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
        log.info("zenoh router stopped")


def build_hardware(config):
    """The hardware backend named by ``config.backend``: ``sim`` here, the brick's others
    (``ev3dev``, ``ideal``) as :func:`agents.main.build_brick_hardware` builds them."""
    if config.backend == "sim":
        params = load_plant_file(config.plant_file) if config.plant_file else PlantParams()
        return SimBackend(
            RobotPlant(params, pose=config.initial_pose, seed="%s-plant" % config.robot_id)
        )
    return build_brick_hardware(config)


def build_agent_link(config, stop=None):
    """The agent's link named by ``config.link``: zenoh (mutual TLS as the robot's own
    identity when ``config.certs`` is set), or UDP to a gateway.

    ``stop`` the process's stop flag, watched while the zenoh session connects
    (ConnectCancelled once it is set)."""
    if config.link == "zenoh":
        return ZenohAgentLink(
            config.robot_id,
            cluster=config.cluster,
            router=config.router,
            lease_ms=config.lease_ms,
            wake=wake_enabled(),
            zenoh_extra=zenoh_security(config.certs, config.robot_id, config.router),
            stop=stop,
        )
    return build_udp_link(config)


def run_agent(config, stop, link=None):
    """Run one agent until ``stop()``; motors are stopped on every exit path.

    The motors are stopped before the link connects, and stay stopped while the agent
    waits for its router ("waiting for the router at ..."); a stop meanwhile closes the
    hardware and returns None.  Otherwise returns the agent's runtime."""
    hardware = build_hardware(config)
    hardware.stop()
    try:
        if link is None:
            link = build_agent_link(config, stop)
    except ConnectCancelled:
        hardware.close()
        log.info("[%s] agent stopped before the router was reached (motors off)", config.robot_id)
        return None
    except BaseException:
        hardware.close()
        raise
    settle_heap()
    return run_agent_loop(config, hardware, link, stop)


def build_reference(config):
    """Return the reference path described by the coordinator config."""
    if config.reference_kind == "line":
        heading = "path" if config.reference_heading_follows_path else config.reference_heading_rad
        return LineReference(
            origin_m=config.reference_origin_m,
            velocity_mps=config.reference_velocity_mps,
            heading_rad=heading,
            shape=config.reference_shape,
        )
    pose = (
        tuple(config.reference_origin_m)
        + (config.reference_heading_rad,)
        + tuple(config.reference_shape)
    )
    return ConstantReference(pose)


def controller_spec(config):
    """The ``[controller]``-style spec of ``config``: ``kind`` = ``config.controller`` and
    the gains of ``controller_gains`` (for pd over the ``pd_*`` keys).  ConfigError for a
    ``kind`` among the gains and ``actuation`` other than velocity."""
    spec = {"kind": config.controller}
    if config.controller == "pd":
        spec.update(pd_alias_gains(config))
    gains = config.controller_gains
    if isinstance(gains, str):  # a config built without the schema (old callers)
        gains = parse_inline_gains(gains)
    if "kind" in gains:
        raise ConfigError(
            "controller.kind: the controller kind is the config key 'controller' "
            "(--set controller=%s)" % (gains["kind"],)
        )
    spec.update(gains)
    if spec.get("actuation", "velocity") != "velocity":
        raise ConfigError(
            "controller.actuation = %r: a live coordinator drives velocity agents "
            "(actuation = 'velocity'); torque actuation is for the lockstep simulator"
            % (spec["actuation"],)
        )
    return spec


def build_controller(config, cluster):
    """The controller named by ``config.controller``; gains from ``controller_gains`` (set by
    ``--set controller.KEY=VALUE``; for pd they override the ``pd_*`` keys).

    Raises ConfigError naming the gain (``controller.kq``) for an unknown or bad gain, and for
    ``controller.actuation`` other than velocity (torque actuation is the simulator's)."""
    spec = controller_spec(config)
    try:
        return make_controller(spec, cluster)
    except ConfigError as exc:
        if str(exc).startswith("controller %r:" % (config.controller,)):
            raise  # make_controller already named it
        raise ConfigError("controller %s: %s" % (config.controller, exc)) from exc


def log_safety(settings, world):
    """Say whether the safety filter is on (and with what), or loudly that it is off."""
    if not settings.enabled:
        log.warning(
            "safety filter OFF (safety.enabled = false): nothing keeps the robots from "
            "driving into each other or the world"
        )
        return
    log.info(
        "safety filter on: margin %.3f m, gain %g 1/s, look-ahead %.3f m; %d obstacles%s",
        settings.margin_m,
        settings.gain,
        settings.lookahead_m,
        len(world.circles) + len(world.polygons),
        ", arena [%g, %g] x [%g, %g] m" % tuple(world.arena) if world.arena else ", no arena",
    )


def build_world(config):
    """The obstacles and arena of ``config.world_file`` (an empty world without one);
    ConfigError naming the file and the key for a bad one."""
    if not config.world_file:
        return World()
    return load_world_file(config.world_file)


def check_coordinator_config(config):
    """Build what the coordinator builds from ``config`` before it connects: the cluster, the
    reference, the controller with its gains, and the world file.  Returns ``(cluster,
    reference, controller)``; raises ConfigError naming the first bad key (``cluster up``
    calls it before any process starts)."""
    build_world(config)
    if tuple(config.robots) == ("auto",):
        return _auto_formation(config)
    cluster = make_cluster_for(config.kind, len(config.robots))
    reference = build_reference(config)
    if reference.n_pose != cluster.n_pose:
        raise ConfigError(
            "reference_shape has %d values but a %r cluster of %d robots has %d "
            "shape variables"
            % (reference.n_pose - 3, config.kind, len(config.robots), cluster.n_pose - 3)
        )
    return cluster, reference, build_controller(config, cluster)


#: robots = auto without a reference_shape for max_robots robots: the formation is a ring
#: of max_robots places this far apart (neighbour to neighbour), m
AUTO_RING_SPACING_M = 0.5


def _auto_formation(config):
    """``(cluster, reference, controller)`` of ``robots = auto``: an ``n`` formation of
    ``max_robots`` robots, whose outline the robots found fill (docs/formations.md): the
    ``reference_shape`` when it has that formation's ``2 max_robots - 3`` values, else a
    ring with neighbours ``AUTO_RING_SPACING_M`` apart."""
    if config.kind != "n":
        raise ConfigError("robots = auto: the robots join an n formation: set kind = n")
    count = int(config.max_robots)
    if count < 2:
        raise ConfigError(
            "robots = auto needs max_robots >= 2: the formation's size when every robot is "
            "there (--set max_robots=M)"
        )
    cluster = make_cluster_for("n", count)
    shape = tuple(config.reference_shape)
    if len(shape) != cluster.n_pose - 3:
        radius_m = AUTO_RING_SPACING_M / (2.0 * math.sin(math.pi / count))
        points = [
            (radius_m * math.cos(2.0 * math.pi * k / count),
             radius_m * math.sin(2.0 * math.pi * k / count))
            for k in range(count)
        ]  # fmt: skip
        shape = ()
        for k in range(1, count):
            shape += points[k] if k < count - 1 else points[k][:1]
    reference = build_reference(config._replace(reference_shape=shape))
    return cluster, reference, build_controller(config, cluster)


def run_coordinator(config, stop, link=None):
    """Run the coordinator until ``stop()``; robots are commanded to stop at the end.

    The configuration is checked first (ConfigError before any connection); while the
    router is not reachable it logs "waiting for the router at ..." and a stop meanwhile
    returns None.  Otherwise returns the coordinator's runtime."""
    cluster, reference, controller = check_coordinator_config(config)
    world = build_world(config)
    if link is None:
        try:
            link = ZenohCoordinatorLink(
                cluster=config.cluster,
                router=config.router,
                wake=wake_enabled(),
                zenoh_extra=zenoh_security(config.certs, COORDINATOR, config.router),
                stop=stop,
            )
        except ConnectCancelled:
            log.info("coordinator stopped before the router was reached")
            return None
    # wall-clock microseconds: a restarted coordinator's commands outrank the old ones
    runtime = CoordinatorRuntime(
        config,
        cluster,
        controller,
        reference,
        link,
        first_cmd_seq=wall_clock_seq(),
        world=world,
        controller_spec=controller_spec(config),
    )
    log.info(
        "coordinator up: cluster %s, robots %s, controller %s, period %.3f s",
        config.cluster,
        ",".join(config.robots),
        config.controller,
        config.control_period_s,
    )
    log_safety(runtime.safety_settings, world)
    settle_heap()
    try:
        run_coordinator_realtime(runtime, config.control_period_s, stop)
        runtime.stop_all(time.monotonic())
    finally:
        link.close()
        log.info("coordinator stopped")
    return runtime
