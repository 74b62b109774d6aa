"""The transport seam: what agents and the coordinator need from a network.

Links move *encoded frames* (bytes) tagged with a channel; encoding, validation and
counting of bad frames happen in the runtimes, so every link implementation (zenoh,
UDP, in-process) and the fault layer stay byte-transparent.

Agent side (:class:`AgentLink`): sends ``state``/``truth`` frames, answers ``info``
queries, receives ``cmd`` and ``fault`` frames for its own robot only.
Coordinator side (:class:`CoordinatorLink`): receives every robot's ``state`` and
``truth``, sends ``cmd`` to one robot, publishes ``status``, sees which robots are
present (liveliness), and answers the operators' formation requests
(:meth:`CoordinatorLink.formation_requests`).

Links never block in ``receive``: they return what has arrived (and, for links with
a fault layer, what is due) at local time ``now_s``.

Brick-side module: Python 3.5 compatible, standard library only.
"""

import abc

STATE = "state"
CMD = "cmd"
INFO = "info"
FAULT = "fault"
TRUTH = "truth"
STATUS = "status"

AGENT_OUT = (STATE, TRUTH)
AGENT_IN = (CMD, FAULT)


class AgentLink(metaclass=abc.ABCMeta):
    """The agent's end of the network, bound to one robot id."""

    robot_id = None

    @abc.abstractmethod
    def send(self, channel, payload, now_s):
        """Send an encoded frame on ``channel`` (``state`` or ``truth``) at local time now_s."""

    @abc.abstractmethod
    def receive(self, now_s):
        """Return ``[(channel, payload), ...]`` arrived by ``now_s`` (``cmd`` or ``fault``)."""

    def set_info(self, payload):
        """Set the encoded ``info`` frame that answers info queries (default: ignored)."""

    def coordinator_present(self):
        """True/False if the link can see the coordinator's liveliness, else None."""
        return None

    def close(self):
        """Release the link (idempotent)."""


class CoordinatorLink(metaclass=abc.ABCMeta):
    """The coordinator's end of the network, for one cluster."""

    @abc.abstractmethod
    def send(self, robot_id, channel, payload, now_s):
        """Send an encoded frame (``cmd``, or ``fault`` from tools) to one robot."""

    @abc.abstractmethod
    def publish_status(self, payload, now_s):
        """Publish an encoded ``status`` frame for the whole cluster."""

    @abc.abstractmethod
    def receive(self, now_s):
        """Return ``[(robot_id, channel, payload), ...]`` arrived by ``now_s``."""

    @abc.abstractmethod
    def present_robots(self):
        """Return the frozenset of robot ids whose liveliness token is alive."""

    def query_info(self, robot_id, timeout_s=1.0):
        """Return the robot's encoded ``info`` frame, or None if it does not answer."""
        return None

    def request_info(self, robot_id):
        """Ask for the robot's ``info`` without waiting: the reply, if any, comes out of
        a later :meth:`receive` as ``(robot_id, "info", payload)``.  Default: no reply
        (a link without info queries)."""

    def formation_requests(self):
        """Return the formation requests that arrived since the last call, as a list of
        ``(payload, reply)``: ``payload`` the request's bytes (an encoded
        ``FormationRequest``, not yet decoded), ``reply`` a function that takes the
        encoded ``FormationReply`` (bytes) and sends it to the requester.

        Call each ``reply`` once, from the loop that called this method (a second call is
        ignored); it never raises (a requester that has gone is only logged).  A request
        left unanswered is dropped (the requester sees no reply) at the next call or at
        :meth:`close`.  Default: ``[]`` (a link without formation requests).
        """
        return []

    def close(self):
        """Release the link (idempotent)."""
