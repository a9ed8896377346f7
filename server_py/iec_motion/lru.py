"""Values kept in memory by key within a budget, the least recently used forgotten first.

What the engines and the service keep of what they built (prepared signals, a session's
candidates, clip positions, wire forms) so that asking again is cheap, without letting a
large library's worth pile up. The budget counts what `cost` says of each value (by
default 1: a number of values); the newest value always stays, even one over the budget
alone (whoever must not keep such a value checks before `put`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator
from typing import Generic, TypeVar

__all__ = ["Lru"]

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


def _one(_value: object) -> int:
    return 1


class Lru(Generic[K, V]):
    def __init__(self, budget: int, cost: Callable[[V], int] = _one) -> None:
        self.budget = budget
        self._cost = cost
        self._kept: OrderedDict[K, V] = OrderedDict()
        self.spent = 0  # the cost of what is kept

    def get(self, key: K) -> V | None:
        """The value, now the most recently used; None if it is not kept."""
        found = self._kept.get(key)
        if found is not None:
            self._kept.move_to_end(key)
        return found

    def put(self, key: K, value: V) -> None:
        """Keep `value` as the most recently used, forgetting the least recently used
        ones while the budget is exceeded."""
        old = self._kept.pop(key, None)
        if old is not None:
            self.spent -= self._cost(old)
        self._kept[key] = value
        self.spent += self._cost(value)
        while self.spent > self.budget and len(self._kept) > 1:
            _, gone = self._kept.popitem(last=False)
            self.spent -= self._cost(gone)

    def values(self) -> Iterator[V]:
        """What is kept, the least recently used first."""
        return iter(list(self._kept.values()))

    def clear(self) -> None:
        self._kept.clear()
        self.spent = 0

    def __len__(self) -> int:
        return len(self._kept)

    def __contains__(self, key: object) -> bool:
        return key in self._kept
