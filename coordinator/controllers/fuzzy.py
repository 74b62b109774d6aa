"""A small vectorised Mamdani fuzzy engine and the thesis's rule bases (tables 3.1-3.3, 5.1).

Why our own engine: scikit-fuzzy and simpful take 34-47 ms per evaluation, far too slow for a
25 ms control loop; this one evaluates a whole vector of inputs in a few tens of microseconds
(numpy only, no Python loop over rules or samples).  scikit-fuzzy serves as the test oracle
(tests/coordinator/test_fuzzy.py: agreement to 1e-9 on the same sampled output universe).

API::

    e = FuzzyVariable.uniform(SEVEN)                       # inputs on [-1, 1], shoulder ends
    out = FuzzyVariable.uniform(SEVEN, ends="extended")    # output on [-4/3, 4/3]
    engine = MamdaniEngine((e, e), out, rules_from_table(TABLE_3_1, SEVEN, SEVEN))
    y = engine.evaluate(error_normalised, error_rate_normalised)   # arrays of shape (m,)

    gamma = fasmc_gain(s, s_dot, s_scale, s_dot_scale, gain_small, gain_medium, gain_big)

Membership functions
--------------------
:class:`FuzzySet` is a trapezoid ``(a, b, c, d)``, ``a <= b <= c <= d``: 0 outside
``[a, d]``, rising linearly on ``[a, b]``, 1 on ``[b, c]``, falling linearly on ``[c, d]``.  A
triangle has ``b == c``; a left shoulder is ``(-inf, -inf, c, d)`` (1 for every ``x <= c``), a
right shoulder ``(a, b, inf, inf)``.

:meth:`FuzzyVariable.uniform` builds the partitions the thesis draws (Figs 3.3, 5.3, 5.4): ``n``
sets whose peaks are evenly spaced over the universe ``[lo, hi]`` (spacing
``h = (hi - lo) / (n - 1)``), each interior set the triangle ``(p - h, p, p + h)``, so that the
memberships of neighbouring sets sum to 1 everywhere (a Ruspini partition: every input fires
one or two sets of each variable and at least one rule of a complete table with strength >= 1/2).
On the normalised universe ``[-1, 1]``:

* 7 sets NB NM NS Z PS PM PB (``E``, ``E_dot``, ``Delta Kp``, ``Delta Kd``; Fig 3.3): peaks at
  -1, -2/3, -1/3, 0, 1/3, 2/3, 1 (``h = 1/3``);
* 5 sets NB NS Z PS PB (``s`` of table 5.1; Fig 5.3): peaks -1, -1/2, 0, 1/2, 1;
* 3 sets N Z P (``s_dot`` of table 5.1): peaks -1, 0, 1; and KS KM KB for ``gamma`` (Fig 5.4).

The two end sets come in three flavours (``ends=``):

* ``"shoulder"`` (inputs): NB = ``(-inf, -inf, -1, -1 + h)``, PB = ``(1 - h, 1, inf, inf)``.
  Inputs are clipped to the universe before fuzzification, so on the clipped domain the
  shoulder and the end-peaked triangle coincide; the shoulder states the intent (an input
  beyond the universe is fully "big") and keeps the partition valid without the clip.
* ``"extended"`` (outputs, our fix of erratum 9): the end sets are *full* triangles
  ``(-1 - h, -1, -1 + h)`` and ``(1 - h, 1, 1 + h)`` and the output universe is widened to
  ``[-1 - h, 1 + h]`` (``[-4/3, 4/3]`` for 7 sets, ``[-2, 2]`` for 3).  Every set is then
  symmetric about its peak, so a rule base in which one output set alone fires defuzzifies to
  exactly that set's peak (NB -> -1, NS -> -1/3, ..., PB -> +1), and the reachable output range
  is exactly ``[-1, 1]`` (see below).
* ``"triangle"`` (the naive reading of the thesis's figures, kept to document erratum 9): end
  triangles peaked at the universe's ends, ``(-1, -1, -1 + h)`` and ``(1 - h, 1, 1)``, output
  universe ``[-1, 1]``.  A shoulder set on ``[-1, 1]`` is the same set there, so shoulders
  alone do not fix the erratum: the centroid of the lone PB set is ``1 - h/3 = 8/9 = 0.889``
  for 7 sets (0.8889 sampled), and no input can push the output beyond that.  We widen the
  output universe rather than rescaling the output by 9/8 because widening keeps every set's
  centroid at its peak (rescaling would move PS from 1/3 to 0.375).

Inference (Mamdani)
-------------------
* AND: ``min`` of the antecedent memberships (a ``None`` antecedent is "don't care",
  membership 1);
* rules with the same consequent: ``max`` (OR) of their firing strengths;
* implication: ``min`` (each output set clipped at its strength);
* aggregation: ``max`` over the clipped output sets;
* defuzzification: the centroid of the aggregated set, computed on a fixed uniform sampling of
  the output universe (``samples`` points, default 321: for the "extended" 7-set and 3-set
  outputs every breakpoint is a sample) with the aggregate taken as piecewise linear between
  samples - exactly what ``skfuzzy.defuzz(x, mf, "centroid")`` computes, written as two dot
  products with precomputed weights.

Reachable output range: with "extended" outputs the centroid lies in ``[-1, 1]`` (to rounding,
~1e-15: the part of the aggregate beyond ``+1`` comes from PB alone and mirrors PB's clipped
shape on ``[1 - h, 1]``, which the aggregate dominates; likewise at ``-1``), and it reaches
``+1`` (``-1``) exactly when PB (NB) is the only set that fires - e.g. table 3.1 at
``E = E_dot = -1``, or the priority rule with ``P`` fully High.  With "triangle" outputs it is
``[-8/9, 8/9]``.

The thesis's rule bases
-----------------------
* :data:`TABLE_3_1` (``Delta Kp``) and :data:`TABLE_3_2` (``Delta Kd``): rows ``E_c``
  (NB..PB), columns ``E_dot`` (NB..PB), "provided that P is Low".  Erratum 6 applied:
  table 3.1 row Z column NM prints "PN", which is no set - it is PM (the classic fuzzy-PID
  ``Delta Kp`` table these rows follow has PM there, and PM keeps row Z monotone); the
  printed header "NX" is NS.
* Table 3.3, the priority input ``P`` (sets Low, High on ``[0, 1]``, Fig 3.4): "when P is Low
  the rules of tables 3.1/3.2 apply; when P is High the output is NB".  In Mamdani terms
  (:func:`priority_rules`): every table rule gets the extra antecedent "P is Low" (AND = min),
  and one more rule "IF P is High THEN NB" (with no condition on ``E``, ``E_dot``: its strength
  is ``mu_High(P)`` itself, not its ``min`` with error memberships, which are below 1 between
  the set peaks - a 2 x 7 x 7 table with an all-NB High plane would not reach NB fully).
  Aggregation by max blends the two: ``P`` fully Low gives exactly the table's output, ``P``
  fully High exactly NB (-1), and in between the NB set grows as the table rules shrink.
  :func:`priority_variable` builds Low = ``(-inf, -inf, p0, p1)``, High = ``(p0, p1, inf,
  inf)`` (default ``p0 = 0, p1 = 1``: ``mu_High(P) = P``).
* :data:`TABLE_5_1` (``gamma_i`` of FASMC): rows ``s_dot`` (N, Z, P), columns ``s`` (NB..PB),
  outputs KS, KM, KB; see :func:`fasmc_gain`.

Pure numpy: no clock, no I/O, no logging.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from coordinator.arrays import finite_number

__all__ = [
    "FIVE",
    "GAMMA_SETS",
    "PRIORITY_HIGH_CONSEQUENT",
    "PRIORITY_SETS",
    "SEVEN",
    "TABLE_3_1",
    "TABLE_3_2",
    "TABLE_5_1",
    "THREE",
    "FuzzySet",
    "FuzzyVariable",
    "MamdaniEngine",
    "Rule",
    "delta_gain_engine",
    "fasmc_gain",
    "priority_rules",
    "priority_variable",
    "rules_from_table",
]

#: The 7-set partition of E, E_dot, Delta Kp, Delta Kd (Fig 3.3).
SEVEN = ("NB", "NM", "NS", "Z", "PS", "PM", "PB")
#: The 5-set partition of the sliding variable s (table 5.1, Fig 5.3).
FIVE = ("NB", "NS", "Z", "PS", "PB")
#: The 3-set partition of s_dot (table 5.1, Fig 5.3).
THREE = ("N", "Z", "P")
#: The output sets of gamma (table 5.1, Fig 5.4): small, medium, big gain.
GAMMA_SETS = ("KS", "KM", "KB")
#: The sets of the priority input P (table 3.3, Fig 3.4).
PRIORITY_SETS = ("Low", "High")
#: Table 3.3: the output when P is High.
PRIORITY_HIGH_CONSEQUENT = "NB"

#: Table 3.1, Delta Kp "provided that P is Low": rows E_c NB..PB, columns E_dot NB..PB.
#: Erratum 6 applied: row Z, column NM is PM (printed "PN").
TABLE_3_1 = (
    ("PB", "PB", "PM", "PM", "PS", "Z", "Z"),
    ("PB", "PB", "PM", "PS", "PS", "Z", "NS"),
    ("PM", "PM", "PM", "PS", "Z", "NS", "NS"),
    ("PM", "PM", "PS", "Z", "NS", "NM", "NM"),
    ("PS", "PS", "Z", "NS", "NS", "NM", "NM"),
    ("PS", "Z", "NS", "NM", "NM", "NM", "NB"),
    ("Z", "Z", "NM", "NM", "NM", "NB", "NB"),
)

#: Table 3.2, Delta Kd "provided that P is Low": rows E_c NB..PB, columns E_dot NB..PB.
TABLE_3_2 = (
    ("PS", "NS", "NB", "NB", "NB", "NM", "PS"),
    ("PS", "NS", "NB", "NM", "NM", "NS", "Z"),
    ("Z", "NS", "NM", "NM", "NS", "NS", "Z"),
    ("Z", "NS", "NS", "NS", "NS", "NS", "Z"),
    ("PB", "PS", "PS", "PS", "PS", "PS", "PB"),
    ("PB", "PM", "PM", "PM", "PS", "PS", "PB"),
    ("PB", "PM", "PM", "PM", "PS", "PS", "PB"),
)

#: Table 5.1, gamma_i of FASMC: rows s_dot N, Z, P; columns s NB, NS, Z, PS, PB.
TABLE_5_1 = (
    ("KB", "KB", "KM", "KM", "KM"),
    ("KB", "KM", "KS", "KM", "KB"),
    ("KM", "KM", "KM", "KB", "KB"),
)

#: Default number of samples of the output universe used by the centroid.
DEFAULT_SAMPLES = 321

_ENDS = ("shoulder", "extended", "triangle")


@dataclass(frozen=True)
class FuzzySet:
    """A trapezoidal fuzzy set ``(a, b, c, d)`` named ``name`` (see the module docstring).

    ``a <= b <= c <= d``; ``a = b = -inf`` for a left shoulder, ``c = d = +inf`` for a right
    shoulder; ``b`` and ``c`` are otherwise finite.  ValueError for anything else.
    """

    name: str
    a: float
    b: float
    c: float
    d: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("a fuzzy set needs a non-empty name, got %r" % (self.name,))
        values = []
        for field in ("a", "b", "c", "d"):
            try:
                v = float(getattr(self, field))
            except (TypeError, ValueError) as exc:
                raise ValueError("fuzzy set %s: %s must be a number" % (self.name, field)) from exc
            if math.isnan(v):
                raise ValueError("fuzzy set %s: %s is NaN" % (self.name, field))
            object.__setattr__(self, field, v)
            values.append(v)
        a, b, c, d = values
        if not (a <= b <= c <= d):
            raise ValueError("fuzzy set %s: need a <= b <= c <= d, got %r" % (self.name, values))
        if (math.isinf(a) and a != b) or (math.isinf(d) and d != c):
            raise ValueError(
                "fuzzy set %s: an infinite a (d) needs b = a (c = d): shoulders are "
                "(-inf, -inf, c, d) and (a, b, inf, inf), got %r" % (self.name, values)
            )
        if b == math.inf or c == -math.inf:
            raise ValueError("fuzzy set %s: empty core %r" % (self.name, values))

    @classmethod
    def triangle(cls, name: str, left: float, peak: float, right: float) -> FuzzySet:
        """The triangle ``(left, peak, peak, right)``."""
        return cls(name, left, peak, peak, right)

    @classmethod
    def left_shoulder(cls, name: str, top: float, foot: float) -> FuzzySet:
        """1 for ``x <= top``, falling linearly to 0 at ``foot``."""
        return cls(name, -math.inf, -math.inf, top, foot)

    @classmethod
    def right_shoulder(cls, name: str, foot: float, top: float) -> FuzzySet:
        """0 for ``x <= foot``, rising linearly to 1 at ``top`` and 1 beyond."""
        return cls(name, foot, top, math.inf, math.inf)

    def membership(self, x: Any) -> np.ndarray:
        """Membership degree of ``x`` (any shape), in [0, 1]."""
        x = np.asarray(x, dtype=float)
        return _memberships(x.reshape(-1), _edges([self]))[:, 0].reshape(x.shape)


#: :func:`_edges` of some sets: six arrays of shape ``(n_sets,)`` and the ``vertical`` flag
_Edges = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]


def _edges(sets: Sequence[FuzzySet]) -> _Edges:
    """Precomputed ``(slope_up, offset_up, slope_down, offset_down, a, d, vertical)``.

    The membership is ``clip(min(x slope_up + offset_up, x slope_down + offset_down), 0, 1)``
    (a shoulder's missing edge is the constant 1), set to 0 outside ``[a, d]`` when some set
    has a vertical (``a == b`` or ``c == d``, finite) edge.
    """
    a = np.array([s.a for s in sets])
    b = np.array([s.b for s in sets])
    c = np.array([s.c for s in sets])
    d = np.array([s.d for s in sets])
    rises = b > a  # finite a < b: sloped rising edge; otherwise vertical, or none (shoulder)
    falls = d > c
    a_f = np.where(rises, a, 0.0)
    d_f = np.where(falls, d, 0.0)
    inv_rise = np.where(rises, 1.0 / (np.where(rises, b, 1.0) - a_f), 0.0)
    inv_fall = np.where(falls, 1.0 / (d_f - np.where(falls, c, -1.0)), 0.0)
    vertical = bool(((~rises) & np.isfinite(a)).any() or ((~falls) & np.isfinite(d)).any())
    return (
        inv_rise,
        np.where(rises, -a_f * inv_rise, 1.0),
        -inv_fall,
        np.where(falls, d_f * inv_fall, 1.0),
        a,
        d,
        vertical,
    )


def _memberships(x: np.ndarray, edges: _Edges) -> np.ndarray:
    """Memberships of the points ``x`` (shape ``(m,)``) in every set: shape ``(m, n_sets)``."""
    slope_up, offset_up, slope_down, offset_down, a, d, vertical = edges
    xc = x[:, None]
    mu = np.minimum(xc * slope_up + offset_up, xc * slope_down + offset_down)
    mu = np.minimum(np.maximum(mu, 0.0), 1.0)
    if vertical:  # vertical edges: 0 outside [a, d]
        mu = np.where((xc >= a) & (xc <= d), mu, 0.0)
    return mu


class FuzzyVariable:
    """A linguistic variable: named fuzzy sets on a universe ``(lo, hi)``.

    ``FuzzyVariable(sets, universe=(-1.0, 1.0))``; set names must be unique.  As an input,
    crisp values are clipped to the universe before fuzzification; as an output, the universe
    is the domain the centroid is computed on.  See :meth:`uniform` for the thesis's
    partitions.
    """

    def __init__(self, sets: Sequence[FuzzySet], universe: Sequence[float] = (-1.0, 1.0)):
        sets = tuple(sets)
        if not sets or not all(isinstance(s, FuzzySet) for s in sets):
            raise ValueError("a fuzzy variable needs one or more FuzzySet, got %r" % (sets,))
        names = tuple(s.name for s in sets)
        if len(set(names)) != len(names):
            raise ValueError("fuzzy set names must be unique, got %r" % (names,))
        try:
            lo, hi = universe
        except (TypeError, ValueError) as exc:
            raise ValueError("universe must be (lo, hi), got %r" % (universe,)) from exc
        lo = finite_number("universe lo", lo)
        hi = finite_number("universe hi", hi)
        if not lo < hi:
            raise ValueError("universe must have lo < hi, got %r" % ((lo, hi),))
        self.sets = sets
        self.names = names
        self.universe = (lo, hi)
        self._edges = _edges(sets)
        # the same sets plus a last "don't care" set of membership 1 (for the engine)
        self._edges_any = _edges((*sets, FuzzySet("*", -math.inf, -math.inf, math.inf, math.inf)))

    @classmethod
    def uniform(
        cls, names: Sequence[str], universe: Sequence[float] = (-1.0, 1.0), ends: str = "shoulder"
    ) -> FuzzyVariable:
        """``len(names) >= 2`` sets with evenly spaced peaks over ``universe`` (module docstring).

        ``ends``: ``"shoulder"`` (inputs), ``"extended"`` (outputs: full end triangles and the
        universe widened by one peak spacing on each side) or ``"triangle"`` (end-peaked
        triangles, the naive version of erratum 9).
        """
        names = tuple(names)
        if len(names) < 2:
            raise ValueError("a uniform partition needs at least 2 sets, got %r" % (names,))
        if ends not in _ENDS:
            raise ValueError("ends must be one of %s, got %r" % (", ".join(_ENDS), ends))
        lo, hi = (finite_number("universe", v) for v in universe)
        if not lo < hi:
            raise ValueError("universe must have lo < hi, got %r" % ((lo, hi),))
        n = len(names)
        h = (hi - lo) / (n - 1)
        peaks = [lo + k * h for k in range(n)]
        peaks[-1] = hi
        sets = [FuzzySet.triangle(names[k], peaks[k] - h, peaks[k], peaks[k] + h) for k in range(n)]
        if ends == "shoulder":
            sets[0] = FuzzySet.left_shoulder(names[0], lo, lo + h)
            sets[-1] = FuzzySet.right_shoulder(names[-1], hi - h, hi)
        elif ends == "triangle":
            sets[0] = FuzzySet(names[0], lo, lo, lo, lo + h)
            sets[-1] = FuzzySet(names[-1], hi - h, hi, hi, hi)
        else:
            return cls(sets, (lo - h, hi + h))
        return cls(sets, (lo, hi))

    def __repr__(self) -> str:
        return "FuzzyVariable(%r, universe=%r)" % (self.sets, self.universe)

    def index(self, name: str) -> int:
        """Position of the set ``name`` (ValueError naming the known sets if unknown)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(
                "unknown fuzzy set %r; known: %s" % (name, ", ".join(self.names))
            ) from None

    def membership(self, x: Any) -> np.ndarray:
        """Memberships of ``x`` (shape ``(m,)``, clipped to the universe): shape ``(m, n_sets)``."""
        x = np.asarray(x, dtype=float).reshape(-1)
        lo, hi = self.universe
        return _memberships(np.minimum(np.maximum(x, lo), hi), self._edges)

    def _membership_any(self, x: np.ndarray) -> np.ndarray:
        """:meth:`membership` of a validated ``(m,)`` array, plus a last column of ones."""
        lo, hi = self.universe
        return _memberships(np.minimum(np.maximum(x, lo), hi), self._edges_any)


class Rule(NamedTuple):
    """``IF input_0 is antecedent[0] AND ... THEN output is consequent``.

    ``antecedent`` has one set name per engine input, or None for "don't care".
    """

    antecedent: tuple[str | None, ...]
    consequent: str


def rules_from_table(
    table: Sequence[Sequence[str]], row_names: Sequence[str], col_names: Sequence[str]
) -> list[Rule]:
    """Rules ``IF row is row_names[i] AND col is col_names[j] THEN table[i][j]``."""
    table = [tuple(row) for row in table]
    if len(table) != len(row_names) or any(len(row) != len(col_names) for row in table):
        raise ValueError(
            "table must be %d x %d, got %d rows of lengths %r"
            % (len(row_names), len(col_names), len(table), [len(row) for row in table])
        )
    return [
        Rule((row_names[i], col_names[j]), table[i][j])
        for i in range(len(row_names))
        for j in range(len(col_names))
    ]


def priority_rules(
    table: Sequence[Sequence[str]],
    row_names: Sequence[str] = SEVEN,
    col_names: Sequence[str] = SEVEN,
) -> list[Rule]:
    """Table 3.3 around a table: rules on inputs ``(P, E, E_dot)``.

    ``IF P is Low AND E is .. AND E_dot is .. THEN table`` for every cell, plus ``IF P is High
    THEN NB`` (see the module docstring).
    """
    rules = [
        Rule(("Low", *rule.antecedent), rule.consequent)
        for rule in rules_from_table(table, row_names, col_names)
    ]
    rules.append(Rule(("High", None, None), PRIORITY_HIGH_CONSEQUENT))
    return rules


def priority_variable(low_top: float = 0.0, high_top: float = 1.0) -> FuzzyVariable:
    """The priority input ``P`` on ``[0, 1]`` (Fig 3.4): Low and High shoulders.

    ``Low = 1`` for ``P <= low_top`` falling to 0 at ``high_top``; ``High = 1 - Low``.
    ``0 <= low_top < high_top <= 1``.
    """
    lo = finite_number("low_top", low_top)
    hi = finite_number("high_top", high_top)
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError("need 0 <= low_top < high_top <= 1, got %r" % ((lo, hi),))
    return FuzzyVariable(
        (FuzzySet.left_shoulder("Low", lo, hi), FuzzySet.right_shoulder("High", lo, hi)),
        (0.0, 1.0),
    )


class MamdaniEngine:
    """Min-AND, max-OR, min-implication, max-aggregation, centroid Mamdani inference.

    ``MamdaniEngine(inputs, output, rules, samples=321)``: ``inputs`` a sequence of
    :class:`FuzzyVariable`, ``output`` the output :class:`FuzzyVariable`, ``rules`` a sequence
    of :class:`Rule` (one antecedent per input), ``samples`` the number of points of the
    uniform sampling of the output universe the centroid is computed on.

    :meth:`evaluate` ``(*inputs)`` takes one crisp value or 1-D array per input (all the same
    shape ``(m,)``; finite) and returns the defuzzified outputs, same shape.  For repeated
    evaluations on the same inputs (several engines sharing their input variables),
    :meth:`fuzzify` once and :meth:`infer` per engine.
    """

    def __init__(
        self,
        inputs: Sequence[FuzzyVariable],
        output: FuzzyVariable,
        rules: Sequence[Rule],
        samples: int = DEFAULT_SAMPLES,
    ) -> None:
        inputs = tuple(inputs)
        if not inputs or not all(isinstance(v, FuzzyVariable) for v in inputs):
            raise ValueError("inputs must be one or more FuzzyVariable")
        if not isinstance(output, FuzzyVariable):
            raise ValueError("output must be a FuzzyVariable")
        rules = [Rule(tuple(r[0]), r[1]) for r in rules]
        if not rules:
            raise ValueError("a Mamdani engine needs at least one rule")
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 3:
            raise ValueError("samples must be an integer >= 3, got %r" % (samples,))
        n_in = len(inputs)
        for rule in rules:
            if len(rule.antecedent) != n_in:
                raise ValueError("rule %r needs %d antecedents" % (rule, n_in))
        self.inputs = inputs
        self.output = output
        self.rules = tuple(rules)
        # rules sorted by consequent, so that max-OR is one maximum.reduceat
        order = sorted(range(len(rules)), key=lambda k: output.index(rules[k].consequent))
        consequents = [output.index(rules[k].consequent) for k in order]
        # antecedent -> column of that input's memberships; "don't care" -> the extra ones column
        self._columns = [
            np.array(
                [
                    len(var.names) if name is None else var.index(name)
                    for name in (rules[k].antecedent[j] for k in order)
                ]
            )
            for j, var in enumerate(inputs)
        ]
        used = sorted(set(consequents))
        self._starts = np.array([consequents.index(k) for k in used])
        lo, hi = output.universe
        grid = np.linspace(lo, hi, int(samples))
        self.grid = grid
        self._output_mf = output.membership(grid).T[used]  # (n_used, samples)
        # centroid of the piecewise-linear aggregate y on the grid: sum(y * moment) / sum(y * area)
        dx = np.diff(grid)
        area = np.zeros_like(grid)
        area[:-1] += 0.5 * dx
        area[1:] += 0.5 * dx
        moment = np.zeros_like(grid)
        moment[:-1] += dx * (2.0 * grid[:-1] + grid[1:]) / 6.0
        moment[1:] += dx * (grid[:-1] + 2.0 * grid[1:]) / 6.0
        self._weights = np.column_stack((moment, area))

    def __repr__(self) -> str:
        return "MamdaniEngine(%d inputs, %d rules, output %r)" % (
            len(self.inputs),
            len(self.rules),
            self.output.names,
        )

    def fuzzify(self, *inputs: Any) -> tuple[tuple[int, ...], list[np.ndarray]]:
        """``(shape, memberships)`` of the crisp inputs (see :meth:`evaluate` for the checks)."""
        if len(inputs) != len(self.inputs):
            raise ValueError("expected %d inputs, got %d" % (len(self.inputs), len(inputs)))
        arrays = [np.asarray(x, dtype=float) for x in inputs]
        shape = arrays[0].shape
        if len(shape) > 1:
            raise ValueError("inputs must be scalars or 1-D arrays, got shape %s" % (shape,))
        for k, arr in enumerate(arrays):
            if arr.shape != shape:
                raise ValueError(
                    "all inputs must have the same shape: input 0 has %s, input %d %s"
                    % (shape, k, arr.shape)
                )
            if not np.isfinite(arr).all():
                raise ValueError("input %d must be finite, got %r" % (k, arr.tolist()))
        memberships = [
            var._membership_any(arr.reshape(-1)) for var, arr in zip(self.inputs, arrays)
        ]
        return shape, memberships

    def infer(self, fuzzified: tuple[tuple[int, ...], list[np.ndarray]]) -> np.ndarray:
        """Defuzzified outputs of :meth:`fuzzify`'s result (inputs must be this engine's)."""
        shape, memberships = fuzzified
        strength = memberships[0][:, self._columns[0]]
        for mu, cols in zip(memberships[1:], self._columns[1:]):
            strength = np.minimum(strength, mu[:, cols])
        if strength.shape[0] == 0:
            return np.zeros(shape)
        per_set = np.maximum.reduceat(strength, self._starts, axis=1)  # (m, n_used)
        aggregate = np.minimum(per_set[:, :, None], self._output_mf[None, :, :]).max(axis=1)
        moment_area = aggregate @ self._weights
        area = moment_area[:, 1]
        if not (area > 0.0).all():
            raise ValueError("no rule fires for some input: the rule base does not cover it")
        return (moment_area[:, 0] / area).reshape(shape)

    def evaluate(self, *inputs: Any) -> np.ndarray:
        """Defuzzified output for each element of the inputs (scalars or 1-D, same shape).

        Inputs are clipped to their variables' universes.  ValueError for a wrong number of
        inputs, mismatched or >1-D shapes, or non-finite values.
        """
        return self.infer(self.fuzzify(*inputs))


def delta_gain_engine(
    table: Sequence[Sequence[str]],
    priority: FuzzyVariable | None = None,
    samples: int = DEFAULT_SAMPLES,
) -> MamdaniEngine:
    """Engine of ``Delta K`` (normalised, in [-1, 1]) on inputs ``(P, E, E_dot)`` (table 3.3).

    ``table`` is :data:`TABLE_3_1` or :data:`TABLE_3_2`; ``priority`` the P variable (default
    :func:`priority_variable` ``()``); ``E`` and ``E_dot`` are 7-set shoulder partitions of
    ``[-1, 1]``, the output a 7-set "extended" partition.
    """
    p_var = priority_variable() if priority is None else priority
    e_var = FuzzyVariable.uniform(SEVEN)
    out = FuzzyVariable.uniform(SEVEN, ends="extended")
    return MamdaniEngine((p_var, e_var, e_var), out, priority_rules(table), samples)


#: table 5.1's engine, on normalised inputs (s_dot, s): output in [-1, 1] (KS -1, KM 0, KB 1)
_GAMMA_ENGINE = MamdaniEngine(
    (FuzzyVariable.uniform(THREE), FuzzyVariable.uniform(FIVE)),
    FuzzyVariable.uniform(GAMMA_SETS, ends="extended"),
    rules_from_table(TABLE_5_1, THREE, FIVE),
)


def fasmc_gain(
    s: Any,
    s_dot: Any,
    s_scale: Any,
    s_dot_scale: Any,
    gain_small: Any,
    gain_medium: Any,
    gain_big: Any,
) -> np.ndarray:
    """The FASMC fuzzy gain ``gamma_i > 0`` of thesis table 5.1 / eq. 5.9, elementwise.

    ``fasmc_gain(s, s_dot, s_scale, s_dot_scale, gain_small, gain_medium, gain_big)``:

    * ``s``, ``s_dot`` - the sliding variables ``s_i`` and their rates (any units), arrays (or
      scalars) broadcastable together;
    * ``s_scale``, ``s_dot_scale`` - normalising constants (> 0, same units, broadcastable):
      the inputs of the fuzzy system are ``s / s_scale`` and ``s_dot / s_dot_scale``, clipped
      to ``[-1, 1]`` (so ``|s| >= s_scale`` is fully "big");
    * ``gain_small <= gain_medium <= gain_big`` - the gains of the output sets KS, KM, KB
      (all > 0, broadcastable).

    Returns ``gamma`` with the broadcast shape of all arguments (float array; 0-d for scalars).
    The engine (5-set ``s``, 3-set ``s_dot`` shoulder partitions; KS, KM, KB "extended" at -1,
    0, 1; min/max Mamdani, centroid) gives ``y`` in ``[-1, 1]``, mapped piecewise linearly:
    ``gamma = gain_medium + y (gain_medium - gain_small)`` for ``y <= 0`` and
    ``gain_medium + y (gain_big - gain_medium)`` for ``y >= 0``.  So a lone KS / KM / KB
    yields exactly ``gain_small`` / ``gain_medium`` / ``gain_big`` (e.g. ``s = s_dot = 0``
    -> ``gain_small``), and ``gamma >= gain_small > 0`` always.  With ``gain_medium`` the
    midpoint the map is affine and this is exactly Mamdani on an output universe in gain
    units.  ValueError for non-finite inputs, non-positive scales or gains, or unordered gains.
    """
    names = ("s", "s_dot", "s_scale", "s_dot_scale", "gain_small", "gain_medium", "gain_big")
    arrays = [
        np.asarray(v, dtype=float)
        for v in (s, s_dot, s_scale, s_dot_scale, gain_small, gain_medium, gain_big)
    ]
    shape = np.broadcast_shapes(*(arr.shape for arr in arrays))  # ValueError if incompatible
    for name, arr in zip(names, arrays):
        if not np.isfinite(arr).all():
            raise ValueError("%s must be finite, got %r" % (name, arr.tolist()))
    s_a, sd_a, ss, sds, g_s, g_m, g_b = arrays
    if not ((ss > 0.0).all() and (sds > 0.0).all()):
        raise ValueError("s_scale and s_dot_scale must be > 0")
    if not ((g_s > 0.0).all() and (g_s <= g_m).all() and (g_m <= g_b).all()):
        raise ValueError("need 0 < gain_small <= gain_medium <= gain_big")
    y = _GAMMA_ENGINE.evaluate(
        np.broadcast_to(sd_a / sds, shape).reshape(-1), np.broadcast_to(s_a / ss, shape).reshape(-1)
    ).reshape(shape)
    return np.where(y <= 0.0, g_m + y * (g_m - g_s), g_m + y * (g_b - g_m))
