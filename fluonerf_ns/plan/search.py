"""Choose K of C candidate primaries minimising the objective of ``SubsetEvaluator``.

Exhaustive search where C choose K subsets are affordable (``max_exhaustive``; 16 choose 12 = 1820).
Beyond that a heuristic: greedy forward selection (add the candidate that lowers the objective
most), then swap local search (replace one chosen primary by one unchosen while that lowers the
objective, best swap first) until no single swap helps. Greedy alone can lock in an early choice
that a larger set no longer needs; the swaps undo that, and the result is a local optimum with
respect to every single exchange. Whenever the exhaustive search runs, the heuristic runs too and
its gap to the optimum is reported, so the heuristic's quality is measured, not assumed.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

from rich.progress import track

from fluonerf_ns.plan.objective import SubsetEvaluator


@dataclass
class SearchResult:
    """The chosen subset and how it was found."""

    subset: Tuple[int, ...]
    score: float
    method: str
    """'exhaustive' or 'greedy+swap'."""
    heuristic_subset: Tuple[int, ...]
    heuristic_score: float
    exhaustive_score: Optional[float]
    """The optimum when the exhaustive search ran (None beyond ``max_exhaustive``)."""
    ranking: List[Tuple[float, Tuple[int, ...]]] = field(default_factory=list)
    """Every subset with its score, best first (exhaustive search only)."""
    evaluations: int = 0

    @property
    def heuristic_gap(self) -> Optional[float]:
        """Heuristic's objective minus the exhaustive optimum (0: the heuristic found it)."""
        return None if self.exhaustive_score is None else self.heuristic_score - self.exhaustive_score


def exhaustive(evaluator: SubsetEvaluator, k: int, progress: bool = False) -> List[Tuple[float, Tuple[int, ...]]]:
    """Every k-subset with its score, best first (ties by index order)."""
    subsets = itertools.combinations(range(evaluator.num_candidates), k)
    total = math.comb(evaluator.num_candidates, k)
    if progress:
        subsets = track(subsets, total=total, description=f"scoring {total} subsets", transient=True)
    return sorted(((evaluator.score(s), s) for s in subsets), key=lambda item: item[0])


def greedy_swap(evaluator: SubsetEvaluator, k: int) -> Tuple[Tuple[int, ...], float]:
    """Greedy forward selection then best-improvement single swaps (see the module docstring)."""
    candidates = range(evaluator.num_candidates)
    chosen: List[int] = []
    while len(chosen) < k:
        best = min((c for c in candidates if c not in chosen), key=lambda c: evaluator.score(chosen + [c]))
        chosen.append(best)
    current = tuple(sorted(chosen))
    current_score = evaluator.score(current)
    while True:
        swaps = [
            tuple(sorted(set(current) - {out} | {into}))
            for out in current
            for into in candidates
            if into not in current
        ]
        if not swaps:
            break
        best_swap = min(swaps, key=evaluator.score)
        if evaluator.score(best_swap) >= current_score:
            break
        current, current_score = best_swap, evaluator.score(best_swap)
    return current, current_score


def choose_subset(evaluator: SubsetEvaluator, k: int, max_exhaustive: int = 20000, progress: bool = False) -> SearchResult:
    """The best k-subset: exhaustive when affordable (with the heuristic's gap), else greedy + swaps."""
    if not 1 <= k <= evaluator.num_candidates:
        raise ValueError(f"cannot choose {k} primaries from {evaluator.num_candidates} candidates")
    heuristic, heuristic_score = greedy_swap(evaluator, k)
    if math.comb(evaluator.num_candidates, k) <= max_exhaustive:
        ranking = exhaustive(evaluator, k, progress)
        best_score, best = ranking[0]
        return SearchResult(best, best_score, "exhaustive", heuristic, heuristic_score, best_score, ranking, evaluator.evaluations)
    return SearchResult(heuristic, heuristic_score, "greedy+swap", heuristic, heuristic_score, None, [], evaluator.evaluations)
