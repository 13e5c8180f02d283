"""Property tests: every input class's generated cases (sim.bench.fuzz, hypothesis) are either
accepted when valid or rejected with a typed RlpfDockError naming the mutated field - never an
untyped exception, never a silently accepted invalid input. Seeded, few examples (CI)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from sim.bench import fuzz

CLASSES = fuzz.input_classes()
CI = settings(max_examples=40, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))


def check(outcome: fuzz.Outcome) -> None:
    c = outcome.case
    assert outcome.status != "uncaught", f"{c.kind}: {outcome.message}"
    assert not outcome.silently_accepted, f"{c.kind} (field {c.field}) was accepted"
    assert not outcome.field_missing, f"{c.kind}: the error does not name {c.field}: " \
        f"{outcome.message}"
    if c.invalid is False:
        assert outcome.status == "accepted", f"valid {c.kind} rejected: {outcome.message}"


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_generated_inputs_are_accepted_or_rejected_with_their_field(name, tmp_path):
    cls = CLASSES[name]

    @CI
    @given(cls.cases())
    def prop(case):
        check(fuzz.run_case(cls, case, tmp_path))

    prop()


@pytest.mark.parametrize("name", sorted(set(CLASSES) - {"images"}))
def test_valid_documents_round_trip(name, tmp_path):
    """The unmutated document of each class loads (the strategies start from valid inputs)."""
    cls = CLASSES[name]
    outcomes = []

    @CI
    @given(cls.cases())
    def collect(case):
        if case.invalid is False:
            outcomes.append(fuzz.run_case(cls, case, tmp_path))

    collect()
    assert outcomes and all(o.status == "accepted" for o in outcomes)


def test_cli_outputs_and_arguments(tmp_path):
    """No existing output overwritten without --force, no half file, exit 2 with a message for
    every bad argument or unwritable output, nothing escapes main()."""
    for o in fuzz.cli_campaign(tmp_path):
        assert o.status not in ("uncaught", "overwritten"), f"{o.case.kind}: {o.message}"
        assert not o.silently_accepted, f"{o.case.kind}: {o.message}"


def test_cli_argv_fuzz(tmp_path):
    """Generated argv of scenario show / scan / render with valid and invalid values: exit 0
    exactly when every value is valid, else exit 2 with a message; no output lost."""
    cli = fuzz.InputClass("CLI argv", fuzz.cli_cases, fuzz.run_cli_case)

    @settings(max_examples=150, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(fuzz.cli_cases())
    def prop(case):
        o = fuzz.run_case(cli, case, tmp_path)
        assert o.status not in ("uncaught", "overwritten"), f"{case.payload}: {o.message}"
        assert not o.silently_accepted, f"{case.payload} exited 0"
        assert o.status == "accepted" or case.invalid, f"{case.payload}: {o.message}"

    prop()
