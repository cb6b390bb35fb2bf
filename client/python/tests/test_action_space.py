"""docs/env.md's action-space table against the server: every kind of session's action_spec
is the row the docs give for it (one truth for the action space)."""
import os
import re

import pytest

from driftlab._stubs import pb

DOCS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "docs",
                    "env.md")


def docs_rows():
    """{first cell: (steer_low, steer_high, throttle_low, throttle_high)} of the table."""
    with open(DOCS) as f:
        text = f.read()
    start = text.index("<!-- action-space table: checked by tests -->")
    rows = {}
    for line in text[start:].splitlines()[1:]:
        if not line.startswith("|"):
            if rows:
                break
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        pairs = re.findall(r"\[(-?[\d.]+), (-?[\d.]+)\]", line)
        if len(pairs) == 2:
            rows[cells[0]] = tuple(float(v) for pair in pairs for v in pair)
    return rows


def row(prefix):
    matches = [v for k, v in docs_rows().items() if k.startswith(prefix)]
    assert len(matches) == 1, f"docs/env.md's action table has no single row for {prefix!r}"
    return matches[0]


def spec_of(client, **config):
    session = client.call(client.session_service.CreateSession, pb.CreateSessionRequest(
        session=pb.Session(config=pb.SessionConfig(
            track=pb.TrackSource(track="tracks/straight"), **config))))
    try:
        a = session.action_spec
        assert list(a.names) == ["steer", "throttle"]
        return (a.low[0], a.high[0], a.low[1], a.high[1])
    finally:
        client.call(client.session_service.DeleteSession,
                    pb.DeleteSessionRequest(name=session.name))


def test_the_table_has_its_four_rows():
    assert len(docs_rows()) == 4, docs_rows()


@pytest.mark.parametrize("preset", ["PRESET_UNSPECIFIED", "PRESET_MLT_TGRL", "PRESET_MLT_RL",
                                    "PRESET_CL_TGRL", "PRESET_CL_RL", "PRESET_CAI2020",
                                    "PRESET_MLT_TGRL_NO_END_REWARD", "PRESET_MLT_TGRL_NO_AAS"])
def test_sessions_of_every_preset_match_the_docs(client, preset):
    assert spec_of(client, preset=getattr(pb, preset)) == row("sessions of every paper preset")


def test_sessions_of_the_tuned_preset_match_the_docs(client):
    assert spec_of(client, preset=pb.PRESET_MLT_TGRL_TUNED) == row(
        "sessions and training of the tuned preset")


def test_classical_sessions_match_the_docs(client):
    assert spec_of(client, classical_env=True) == row("sessions with `classical_env`")
