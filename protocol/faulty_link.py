"""The fault layer around any :class:`~protocol.link.AgentLink`.

An agent applies network faults to its *own* traffic: frames it sends pass through
the ``from_robot`` channel, frames it receives through the ``to_robot`` channel of a
:class:`~protocol.faults.DuplexFaults`.  ``fault`` frames (the control plane that
sets the faults) bypass the fault layer, so a partition can always be lifted.

Delayed frames are released from :meth:`send` and :meth:`receive`, i.e. at the
agent's tick rate (10 ms by default), which bounds the added timing error.

Brick-side module: Python 3.5 compatible, standard library only.
"""

from protocol.faults import CLEAR_LINK, DuplexFaults, LinkFaults
from protocol.link import FAULT, AgentLink


class FaultyAgentLink(AgentLink):
    """Wraps ``inner`` (an AgentLink); ``seed`` makes the fault decisions reproducible."""

    def __init__(self, inner, seed=None, faults=CLEAR_LINK, now_s=0.0):
        self.inner = inner
        self.robot_id = inner.robot_id
        self.duplex = DuplexFaults(faults, seed=seed, now_s=now_s)

    @property
    def faults(self):
        """The :class:`~protocol.faults.LinkFaults` in force."""
        return self.duplex.faults

    def apply_fault(self, spec, now_s):
        """Put the wire-form fault map ``spec`` in force (ConfigError if invalid)."""
        self.duplex.apply(LinkFaults.from_dict(spec), now_s)

    def _flush(self, now_s):
        self.duplex.expire(now_s)
        for channel, payload in self.duplex.from_robot.pop_due(now_s):
            self.inner.send(channel, payload, now_s)

    def send(self, channel, payload, now_s):
        self.duplex.expire(now_s)
        self.duplex.from_robot.push((channel, payload), now_s)
        self._flush(now_s)

    def receive(self, now_s):
        self._flush(now_s)
        out = []
        incoming = self.duplex.to_robot
        for item in self.inner.receive(now_s):
            if item[0] == FAULT:
                out.append(item)
            else:
                incoming.push(item, now_s)
        out.extend(incoming.pop_due(now_s))
        return out

    def stats(self):
        """Counters of both directions: ``{"to_robot": {...}, "from_robot": {...}}``."""
        return {
            "to_robot": self.duplex.to_robot.stats.as_dict(),
            "from_robot": self.duplex.from_robot.stats.as_dict(),
        }

    def set_info(self, payload):
        self.inner.set_info(payload)

    def coordinator_present(self):
        return self.inner.coordinator_present()

    def close(self):
        self.inner.close()
