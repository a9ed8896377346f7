"""names.distinct_names: every name a user reads tells its entry apart, and only the
entries that need it lose their plain name."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from iec_motion.names import distinct_names


def test_colliding_names_show_the_folder_the_others_keep_theirs() -> None:
    pairs = [
        ("cmu/daz/01_01", "01_01"),
        ("cmu/mb/01_01", "01_01"),
        ("cmu/mb/02_01", "02_01"),
        ("uploads/walk-0a1b2c3d4e5f", "walk"),
        ("uploads/walk-99887766aabb", "walk"),
    ]
    shown = distinct_names(pairs)
    assert shown["cmu/daz/01_01"] == "daz/01_01" and shown["cmu/mb/01_01"] == "mb/01_01"
    assert shown["cmu/mb/02_01"] == "02_01"
    assert shown["uploads/walk-0a1b2c3d4e5f"] == "walk-0a1b2c3d4e5f"


def test_a_whole_id_that_is_another_entrys_name_gets_the_id_beside_it() -> None:
    shown = distinct_names([("walk", "x"), ("a/x", "x"), ("b", "walk")])
    assert shown == {"walk": "walk [walk]", "a/x": "a/x", "b": "walk"}


def test_a_tail_that_is_another_entrys_name_is_not_used() -> None:
    # "x/01_01" would be mistaken for the entry named "x/01_01" (a name with a slash).
    shown = distinct_names([("a/x/01_01", "01_01"), ("b/y/01_01", "01_01"), ("c", "x/01_01")])
    assert len(set(shown.values())) == 3 and shown["c"] == "x/01_01"


_part = st.text(alphabet="abc_01", min_size=1, max_size=3)


@given(
    st.dictionaries(
        st.lists(_part, min_size=1, max_size=4).map("/".join), _part, min_size=1, max_size=12
    )
)
def test_shown_names_are_distinct_and_come_from_the_entry(entries: dict[str, str]) -> None:
    shown = distinct_names(entries.items())
    assert set(shown) == set(entries)
    assert len(set(shown.values())) == len(shown)
    counts = {n: list(entries.values()).count(n) for n in entries.values()}
    for entry_id, name in entries.items():
        if counts[name] == 1:
            assert shown[entry_id] == name
        else:  # a tail of its own id (whole '/'-parts), the id beside it if need be
            tail = shown[entry_id].removesuffix(f" [{entry_id}]")
            assert ("/" + entry_id).endswith("/" + tail)
