"""Options are one declaration each (engines/options.py): what is declared is what the
proto carries, field for field, and the docs' option tables are the declaration's."""

from __future__ import annotations

import typing
from pathlib import Path

import pytest
from google.protobuf.descriptor import FieldDescriptor

from iec_motion import engines
from iec_motion.engines import ga, option_docs, options
from iec_motion.errors import InvalidArgument
from iec_motion.proto import iec_motion_pb2 as pb
from iec_motion.service import convert, limits

ROOT = Path(__file__).resolve().parents[1]
DECLARATIONS = option_docs.DECLARATIONS

_NUMBERS = {
    int: (FieldDescriptor.TYPE_UINT32, FieldDescriptor.TYPE_INT32, FieldDescriptor.TYPE_UINT64),
    float: (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT),
    bool: (FieldDescriptor.TYPE_BOOL,),
    str: (FieldDescriptor.TYPE_STRING,),
}


@pytest.mark.parametrize(("page", "cls", "message"), DECLARATIONS, ids=lambda x: str(x)[:40])
def test_every_option_is_a_proto_field_and_every_field_an_option(
    page: str, cls: type, message: str
) -> None:
    descriptor = getattr(pb, message).DESCRIPTOR
    declared = options.specs(cls)
    assert sorted(options.proto_field(cls, n) for n in declared) == sorted(
        descriptor.fields_by_name
    )
    for name, (_, hint) in declared.items():
        field = descriptor.fields_by_name[options.proto_field(cls, name)]
        kind, _ = options._args(hint)
        if typing.get_origin(kind) is list:
            assert field.is_repeated and field.type == FieldDescriptor.TYPE_STRING, name
        else:
            assert not field.is_repeated and field.type in _NUMBERS[kind], name


@pytest.mark.parametrize(("page", "cls", "message"), DECLARATIONS, ids=lambda x: str(x)[:40])
def test_the_docs_option_tables_are_the_declarations(page: str, cls: type, message: str) -> None:
    text = (ROOT / page).read_text(encoding="utf-8")
    assert option_docs.documented(text, cls, message) == text, (
        f"{page} is stale: run python -m iec_motion.engines.option_docs"
    )


def test_the_presets_come_from_the_declaration() -> None:
    paper, ours = ga.resolve_options({"preset": "paper"}), ga.resolve_options({})
    for name, (spec, _) in options.specs(ga.GaOptions).items():
        if name not in ("preset", "population"):
            assert getattr(paper, name) == spec.default_for("paper")
            assert getattr(ours, name) == spec.default
    assert (paper.selection, paper.preference) == ("roulette", False)


def test_options_round_trip_through_the_proto() -> None:
    chosen = ga.resolve_options({"preset": "paper", "exploration": 2.5, "immigrants": 2})
    message = convert.fill_message(pb.GaOptions(), ga.GaOptions, chosen.to_dict())
    assert ga.resolve_options(convert.ga_overrides(message)) == chosen
    engine = {"results": 6, "descriptor": "lma", "normalisation": "raw", "entries": ["a", "b"]}
    message = convert.fill_message(pb.RetrieveOptions(), engines.options_class("retrieve"), engine)
    request = pb.CreateSessionRequest(engine=pb.ENGINE_RETRIEVE, retrieve=message)
    assert convert.engine_options(request, "retrieve") == engine


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"exploration": "high"}, "exploration must be a number within 0..10"),
        ({"offspring": 1001}, "offspring must be within 0..1000"),
        ({"unique_children": 1}, "unique_children must be true or false"),
        ({"selection": "rank"}, "selection must be one of"),
        ({"pool_breeding": 2}, "unknown GA options"),
    ],
)
def test_a_bad_option_is_refused_by_name(values: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ga.resolve_options(values)


@pytest.mark.parametrize(("page", "cls", "message"), DECLARATIONS, ids=lambda x: str(x)[:40])
def test_the_services_option_ranges_are_the_declarations(
    page: str, cls: type, message: str
) -> None:
    """What CreateSession refuses at the door (service/limits.py) is what each option
    declares: every bound, from the one declaration, and nothing else."""
    ranges = limits.option_ranges()
    declared = {n: s for n, (s, _) in options.specs(cls).items() if (s.low, s.high) != (None, None)}
    assert {n for m, n in ranges if m == message} == set(declared)
    for name, spec in declared.items():
        low, high = ranges[(message, name)]
        assert (low, high) == (spec.low, spec.high)
        limits.check_options(message, {name: high})  # the bound itself is taken
        with pytest.raises(InvalidArgument, match=f"{name} is .*; this server takes"):
            limits.check_options(message, {name: high + 1})
