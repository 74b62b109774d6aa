"""Reject a frame, count it by reason, and log only the first of each reason.

Every process that takes frames it does not trust -- the agent runtime, the coordinator
runtime, the UDP gateway and ``cluster watch`` -- drops a bad one, counts it under a short
reason (``decode``, ``out_of_range``, ``wrong_id``, ...) and logs the first of each reason
as one warning; later ones of that reason are only counted (a robot sending garbage at
40 Hz must not flood the log).  :class:`RejectCounter` is that one behaviour.

Brick-side module: Python 3.5 compatible, standard library only.
"""

#: what the first rejected frame of a reason logs: ``<prefix><what> (<reason>): <detail>;
#: further ones are only counted``
_MESSAGE = "%s%s (%s): %s; further ones are only counted"


class RejectCounter(dict):
    """``{reason: frames rejected}``, a plain dict of ints, that logs once per reason.

    ``logger`` (a :class:`logging.Logger`) receives one warning for the first frame of
    each reason: ``"<prefix><what> (<reason>): <detail>; further ones are only counted"``
    (``what`` e.g. ``"rejected frame"``, ``prefix`` e.g. ``"[r1] "``).  Read it as the
    dict it is (``counter["decode"]``, ``dict(counter)``, ``json.dumps(counter)``).
    """

    def __init__(self, logger, what="rejected frame", prefix=""):
        super(RejectCounter, self).__init__()
        self._log = logger
        self._what = what
        self._prefix = prefix
        self._logged = set()

    def reject(self, reason, detail, exc_info=False):
        """Count one frame under ``reason`` (str); log ``detail`` (str) if it is the first
        of that reason, with the current exception's traceback when ``exc_info``.
        Returns True when this call logged, False when it only counted."""
        self[reason] = self.get(reason, 0) + 1
        if reason in self._logged:
            return False
        self._logged.add(reason)
        self._log.warning(_MESSAGE, self._prefix, self._what, reason, detail, exc_info=exc_info)
        return True
