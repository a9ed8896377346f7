"""iec_motion.lru: what is kept within the budget, and which goes first."""

from __future__ import annotations

from iec_motion.lru import Lru


def test_the_least_recently_used_goes_first() -> None:
    kept: Lru[str, int] = Lru(2)
    kept.put("a", 1)
    kept.put("b", 2)
    assert kept.get("a") == 1  # now "b" is the least recently used
    kept.put("c", 3)
    assert "b" not in kept and kept.get("b") is None
    assert list(kept.values()) == [1, 3] and len(kept) == 2


def test_the_budget_counts_each_values_cost_and_the_newest_stays() -> None:
    kept: Lru[str, bytes] = Lru(10, len)
    kept.put("a", b"12345")
    kept.put("b", b"1234")
    assert kept.spent == 9 and len(kept) == 2
    kept.put("a", b"123")  # again: its cost is counted once, the new one
    assert kept.spent == 7 and list(kept.values()) == [b"1234", b"123"]
    kept.put("big", b"x" * 20)  # over the budget alone: kept, everything else goes
    assert list(kept.values()) == [b"x" * 20] and kept.spent == 20
    kept.put("c", b"1")
    assert list(kept.values()) == [b"1"] and kept.spent == 1
    kept.clear()
    assert len(kept) == 0 and kept.spent == 0 and not kept
