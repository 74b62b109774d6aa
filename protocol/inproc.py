"""In-process links: a bus that connects agents and a coordinator in one process.

Used by the lockstep simulator (one process, one virtual clock) and by unit tests of
the runtimes.  Delivery is immediate and ordered; wrap an agent's end in
:class:`~protocol.faulty_link.FaultyAgentLink` to add delay, loss and the rest.
Presence is explicit: an agent link is present from creation until ``close()``.
Formation requests: :meth:`InProcBus.submit_formation` queues one (what the operator's
query is on zenoh); the coordinator link's ``formation_requests`` hands it out, and its
reply lands in the returned :class:`FormationCall`.

Brick-side module: Python 3.5 compatible, standard library only.
"""

import collections

from protocol.errors import LinkError
from protocol.link import AGENT_IN, AGENT_OUT, INFO, AgentLink, CoordinatorLink


class FormationCall(object):
    """One formation request submitted on an :class:`InProcBus`.

    ``payload`` (bytes): the request as submitted.  ``reply`` (bytes or None): the
    coordinator's encoded ``FormationReply`` once it answered, None before (and for
    ever if it dropped the request).  ``answered`` (bool): a reply arrived.
    """

    def __init__(self, payload):
        self.payload = payload
        self.reply = None
        self.answered = False

    def _answer(self, payload):
        if not self.answered:  # once, as on zenoh (the query is finalized by the first)
            self.answered = True
            self.reply = bytes(payload)


class InProcBus(object):
    """Holds the queues between one coordinator link and any number of agent links."""

    def __init__(self):
        self._to_agent = {}
        self._to_coordinator = collections.deque()
        self._info = {}
        self._formation = collections.deque()
        self.status = collections.deque(maxlen=1)
        self.status_frames = 0

    def submit_formation(self, payload):
        """Queue a formation request (``payload``: an encoded ``FormationRequest``, bytes)
        for the coordinator; return its :class:`FormationCall` (its ``reply`` is set when
        the coordinator answers, at its next tick)."""
        call = FormationCall(bytes(payload))
        self._formation.append(call)
        return call

    def agent_link(self, robot_id):
        if robot_id in self._to_agent:
            raise LinkError("robot %r already has a link on this bus" % (robot_id,))
        self._to_agent[robot_id] = collections.deque()
        return _InProcAgentLink(self, robot_id)

    def coordinator_link(self):
        return _InProcCoordinatorLink(self)


class _InProcAgentLink(AgentLink):
    def __init__(self, bus, robot_id):
        self.bus = bus
        self.robot_id = robot_id
        self._closed = False

    def send(self, channel, payload, now_s):
        if self._closed:
            raise LinkError("link of %s is closed" % self.robot_id)
        if channel not in AGENT_OUT:
            raise ValueError("an agent cannot send on channel %r" % (channel,))
        self.bus._to_coordinator.append((self.robot_id, channel, payload))

    def receive(self, now_s):
        if self._closed:  # a successor with the same id owns the queue now
            return []
        q = self.bus._to_agent.get(self.robot_id)
        out = list(q) if q else []
        if q:
            q.clear()
        return out

    def set_info(self, payload):
        if not self._closed:
            self.bus._info[self.robot_id] = payload

    def coordinator_present(self):
        return True

    def close(self):
        if not self._closed:
            self._closed = True
            self.bus._to_agent.pop(self.robot_id, None)
            self.bus._info.pop(self.robot_id, None)


class _InProcCoordinatorLink(CoordinatorLink):
    def __init__(self, bus):
        self.bus = bus

    def send(self, robot_id, channel, payload, now_s):
        if channel not in AGENT_IN:
            raise ValueError("the coordinator cannot send on channel %r" % (channel,))
        q = self.bus._to_agent.get(robot_id)
        if q is not None:  # like zenoh: nobody subscribed, nothing delivered
            q.append((channel, payload))

    def publish_status(self, payload, now_s):
        self.bus.status.append(payload)
        self.bus.status_frames += 1

    def receive(self, now_s):
        q = self.bus._to_coordinator
        out = list(q)
        q.clear()
        return out

    def present_robots(self):
        return frozenset(self.bus._to_agent)

    def query_info(self, robot_id, timeout_s=1.0):
        return self.bus._info.get(robot_id)

    def request_info(self, robot_id):
        payload = self.bus._info.get(robot_id)
        if payload is not None:
            self.bus._to_coordinator.append((robot_id, INFO, payload))

    def formation_requests(self):
        q = self.bus._formation
        out = [(call.payload, call._answer) for call in q]
        q.clear()
        return out
