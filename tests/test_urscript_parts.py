"""URScript programs cut into controller-sized parts (curvelab.machine.urscript.urscript_parts):
each part within the limit, and the parts together run the motion and extruder sequence of the
whole program."""

import re

import numpy as np
import pytest
from test_robot_plan import two_squares

from curvelab.errors import InputError
from curvelab.machine.cell import default_cell
from curvelab.machine.planning import plan_robot
from curvelab.machine.urscript import urscript, urscript_parts

_MOTION = re.compile(r"^\s*(servoj|movej)\(\[([^\]]*)\]")
_OUTPUT = re.compile(r"^\s*set_standard_(digital|analog)_out\(\d+, ([^)]*)\)")


def steps(text):
    """The program's motion steps as (kind, q (6,)) and the extruder state (on, level) in
    force during each, parsed back from the text."""
    out, on, level = [], False, 0.0
    for line in text.splitlines():
        m = _MOTION.match(line)
        if m:
            q = np.array([float(x) for x in m.group(2).split(",")])
            out.append((m.group(1), q, (on, level)))
            continue
        m = _OUTPUT.match(line)
        if m and m.group(1) == "digital":
            on = m.group(2) == "True"
        elif m:
            level = float(m.group(2))
    return out


@pytest.fixture(scope="module")
def plan():
    p = plan_robot(two_squares(), default_cell())
    assert p.valid, p.problems
    return p


@pytest.mark.parametrize("sampling", ["dense", "adaptive"])
def test_parts_fit_the_limit_and_replay_the_whole_program(plan, sampling):
    whole = urscript(plan, sampling=sampling)
    limit = 20_000 if sampling == "dense" else len(whole.encode()) // 3
    assert len(whole.encode()) > 2 * limit
    parts = urscript_parts(plan, limit_bytes=limit, sampling=sampling)
    assert len(parts) >= 3
    assert all(len(p.encode()) <= limit for p in parts)
    ref = steps(whole)
    got = []
    for k, text in enumerate(parts):
        assert text.startswith(f"def curvelab_print_{k + 1:03d}():")
        assert text.rstrip().endswith(f"curvelab_print_{k + 1:03d}()")
        s = steps(text)
        assert s[0][0] == "movej" and s[0][2] == (False, 0.0)  # extruder off while moving there
        if got:  # the first movej goes exactly where the previous part ended
            np.testing.assert_array_equal(s[0][1], got[-1][1])
            s = s[1:]
        got += s
    assert len(got) == len(ref)
    for (k0, q0, e0), (k1, q1, e1) in zip(ref, got, strict=True):
        assert k0 == k1 and e0 == e1
        np.testing.assert_array_equal(q0, q1)
    # the extruder switches during the print, so the restoring mattered
    assert len({e for _, _, e in ref}) > 2


@pytest.mark.parametrize("limit", [20_000, 45_000, 80_000])
def test_parts_prefer_cuts_where_the_extruder_is_off(plan, limit):
    """A part ends on an extruding step only when no step of its second half was a travel."""
    parts = urscript_parts(plan, limit_bytes=limit, sampling="dense")
    for text in parts[:-1]:
        s = steps(text)[1:]  # without the movej to the start
        if s[-1][2][0]:
            assert all(e[0] for _, _, e in s[max(1, len(s) // 2) - 1 :])


def test_a_travel_in_the_second_half_becomes_the_cut(plan):
    ref = steps(urscript(plan, sampling="dense"))[1:]
    off = [i for i, (_, _, e) in enumerate(ref) if not e[0]]
    # a limit that fits about 1.3 times the steps up to the end of the travel in the middle
    per_step = len(urscript(plan, sampling="dense").encode()) / len(ref)
    limit = int(1.3 * (off[-1] + 1) * per_step)
    first = steps(urscript_parts(plan, limit_bytes=limit, sampling="dense")[0])[1:]
    assert len(first) == off[-1] + 1 and not first[-1][2][0]


def test_one_part_when_it_fits(plan):
    whole = urscript(plan)
    assert urscript_parts(plan, limit_bytes=len(whole.encode())) == [whole]


def test_too_small_a_limit_is_an_input_error(plan):
    with pytest.raises(InputError, match="limit_bytes"):
        urscript_parts(plan, limit_bytes=500, sampling="dense")
    with pytest.raises(InputError, match="limit_bytes"):
        urscript_parts(plan, limit_bytes=0)
