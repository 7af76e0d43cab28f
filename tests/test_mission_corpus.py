"""The mutated-mission corpus: over 1,000 files made from the shipped missions (sim/bench/
mission_corpus.py, fixed seed). Each is validated in-process by the function the CLI calls; validate accepts it or
refuses it, every refusal one line per problem that names a field (or the file's line) and the fix, nothing escapes,
and every file of a class known to be unsafe or malformed is refused. A handful go through the real CLI."""
from __future__ import annotations

import collections
import re
import subprocess
import sys

import pytest

from sim.bench.mission_corpus import (
    MISSIONS_DIR,
    ROOT,
    corpus,
    largest_valid_mission,
    special_files,
    validate_in_process,
)

CORPUS_SEED = 19
PER_MISSION = 260           # 4 shipped missions: 1,040 files

# A problem's place: a schema field path, a line of the file, or the file itself.
FIELD = r"[a-z_0-9]+(\[\d+\])*(\.[a-z_0-9]+(\[\d+\])*)*"
WHERE = rf"({FIELD}(\.type)?|line \d+(, column \d+)?|\(file\)|\(top level\))"

# For the classes known unsafe, the refusal must be about the mutation, not an accident of it: a line whose field or
# text says what was wrong.
ABOUT = {
    "duplicate_key": lambda where, msg: "duplicate key" in msg,
    "deep_nesting": lambda where, msg: "nested deeper" in msg or "larger than" in msg,
    "alias": lambda where, msg: "alias" in msg or "merge key" in msg,
    "bad_bytes": lambda where, msg: "UTF-8" in msg or "not valid YAML" in msg,
    "unsafe_altitude": lambda where, msg: where.endswith(("altitude_m", "alt_m")),
    "degenerate_path": lambda where, msg: where == "path" and ("stops" in msg or "retraces" in msg),
    "tower_over": lambda where, msg: where.startswith("obstacles[") or where.endswith(".start"),
    "overlapping_towers": lambda where, msg: where.startswith("obstacles[") and "overlap" in msg,
}


def check_output(code: int, err: str, source: str) -> list[tuple[str, str]]:
    """Exit 0 or 1; on 1 every line but the last is '<file>: [warning: ]<where>: <message>', each error with a fix;
    the last '<file>: invalid (N errors)'. Returns the (where, message) of the errors."""
    assert code in (0, 1), err
    assert "Traceback" not in err
    if code == 0:
        return []
    *lines, last = err.rstrip("\n").split("\n")
    assert re.fullmatch(rf"{re.escape(source)}: invalid \(\d+ errors?\)", last), last
    errors = []
    for line in lines:
        m = re.fullmatch(rf"{re.escape(source)}: (warning: )?{WHERE}: (.+)", line)
        assert m, line
        if not m.group(1):
            assert "Fix:" in line, line
            errors.append((m.group(2), m.group(m.lastindex)))
    assert errors, err
    return errors


@pytest.mark.slow
def test_the_mutated_corpus_is_accepted_or_refused_with_one_line_naming_the_field(tmp_path):
    cases = corpus(CORPUS_SEED, PER_MISSION)
    assert len(cases) >= 1000
    assert len({c.kind for c in cases}) == 13
    counts = collections.Counter()
    f = tmp_path / "m.yaml"
    for case in cases:
        f.write_bytes(case.text)
        code, err = validate_in_process(f)
        errors = check_output(code, err, str(f))
        counts[case.kind, code] += 1
        if case.must_refuse:
            assert code == 1, (case.name, case.text[:300])
            about = ABOUT.get(case.kind)
            assert about is None or any(about(w, m) for w, m in errors), (case.name, errors)
    # the corpus exercises both outcomes where they are possible: some mutations are harmless
    assert counts["delete_key", 0] > 0 and counts["delete_key", 1] > 0
    assert counts["extreme_number", 0] > 0 and counts["extreme_number", 1] > 0


def test_every_shipped_mission_still_validates():
    for path in sorted(MISSIONS_DIR.glob("*.yaml")):
        code, err = validate_in_process(path)
        assert code == 0, err


def test_a_mission_with_every_cap_at_its_limit_is_accepted(tmp_path):
    """254 aircraft, 100 towers, 16 paths: the caps refuse only beyond them."""
    f = tmp_path / "largest.yaml"
    f.write_bytes(largest_valid_mission())
    code, err = validate_in_process(f)
    assert code == 0, err


def test_special_files_are_refused_in_process(tmp_path):
    for name, path in special_files(tmp_path):
        code, err = validate_in_process(path)
        ((where, msg),) = check_output(code, err, str(path))
        assert code == 1 and where == "(file)", (name, err)


def _cli(path) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "validate", str(path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    return proc.returncode, proc.stderr


@pytest.mark.slow
def test_a_handful_through_the_real_cli(tmp_path):
    """The CLI process: exit 1 and one line per problem for the worst of each kind, exit 0 for a shipped mission."""
    cases = corpus(CORPUS_SEED, PER_MISSION)
    picked = {}
    for case in cases:
        if case.must_refuse and case.kind in ("alias", "deep_nesting", "unsafe_altitude", "huge_list"):
            if len(case.text) > len(picked.get(case.kind, b"")):
                picked[case.kind] = case.text
    for kind, text in picked.items():
        f = tmp_path / f"{kind}.yaml"
        f.write_bytes(text)
        code, err = _cli(f)
        assert code == 1, (kind, err)
        check_output(code, err, str(f))
    code, err = _cli(ROOT / "missions" / "loiter.yaml")
    assert code == 0, err
    for name, path in special_files(tmp_path)[:2]:        # /dev/zero and a FIFO nobody writes
        code, err = _cli(path)
        assert code == 1 and "(file): " in err and "Traceback" not in err, (name, err)
