"""Where the search presses next after A stopped high on B's stud tops: whether the lever
(where the contact is) or the twist (about the press axis) comes first
(services/executor/press.py: twist_first, next_press)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.executor import press

CFG = press.PressSettings()
STRONG = 2.0 * CFG.search_twist_nm  # N m: well past the twist threshold


def rotate(v_b: list[float], b_yaw: float) -> np.ndarray:
    """A vector given in B's frame, in the base frame."""
    c, s = math.cos(b_yaw), math.sin(b_yaw)
    return np.array([c * v_b[0] - s * v_b[1], s * v_b[0] + c * v_b[1]])


def first_press(lever_b: list[float], twist: float, b_yaw: float = 0.0,
                ) -> tuple[np.ndarray, float]:
    """The next press (shift in B's frame, m; turn, rad) after a first press at the aligned
    place with the contact at ``lever_b`` (B's frame, m)."""
    xy0, yaw0 = np.array([0.6, -0.4]), 0.3
    nxt = press.next_press(xy0, yaw0, yaw0, rotate(lever_b, b_yaw), twist, [(xy0, yaw0)],
                           b_yaw, CFG)
    assert nxt is not None
    return rotate(list(nxt[0] - xy0), -b_yaw), nxt[1] - yaw0


@pytest.mark.parametrize("b_yaw", [0.0, 0.4])
@pytest.mark.parametrize("twist", [STRONG, -STRONG])
def test_an_end_wall_contact_shifts_first_whatever_the_twist(b_yaw: float, twist: float) -> None:
    # A 1.1 mm along B's long axis rests its -x end wall on the outer studs; the uneven
    # load on the two studs twists A either way, and the lever still says where A is.
    shift, turn = first_press([-0.027, 0.006], twist, b_yaw)
    np.testing.assert_allclose(shift, [-CFG.search_step, 0.0], atol=1e-9)
    assert turn == 0.0


def test_a_side_contact_shifts_first_whatever_the_twist() -> None:
    shift, turn = first_press([0.002, 0.0125], -STRONG)
    np.testing.assert_allclose(shift, [0.0, CFG.search_step], atol=1e-9)
    assert turn == 0.0


@pytest.mark.parametrize("b_yaw", [0.0, 0.4])
def test_a_central_contact_with_a_strong_twist_turns_first(b_yaw: float) -> None:
    # Two opposite corners on the studs: their mean is central (here just outside the band
    # where no shift is offered at all, so a shift was available and the turn still won).
    shift, turn = first_press([0.003, -0.0045], STRONG, b_yaw)
    np.testing.assert_allclose(shift, [0.0, 0.0], atol=1e-12)
    assert turn == pytest.approx(CFG.search_yaw)
    shift, turn = first_press([0.003, -0.0045], -STRONG, b_yaw)
    assert turn == pytest.approx(-CFG.search_yaw)


def test_a_weak_twist_never_turns_first() -> None:
    shift, turn = first_press([0.003, -0.0045], 0.5 * CFG.search_twist_nm)
    assert turn == 0.0 and np.linalg.norm(shift) == pytest.approx(CFG.search_step)


def test_a_corner_turns_first_only_when_a_turn_against_the_twist_lands_there() -> None:
    # A turned +theta lands on (+22.5, -12) and (-22.5, +12) mm and reads a negative twist:
    # one of those corners with that twist is the turn; with the other twist it is a shift
    # across the corner (towards the end wall first: the larger score).
    corner = [0.0225, -0.012]
    shift, turn = first_press(corner, -STRONG)
    np.testing.assert_allclose(shift, [0.0, 0.0], atol=1e-12)
    assert turn == pytest.approx(-CFG.search_yaw)
    shift, turn = first_press(corner, STRONG)
    assert turn == 0.0
    np.testing.assert_allclose(shift, [0.0, -CFG.search_step], atol=1e-9)  # y scores 0.8 > 0.75
    assert press.twist_first(np.array([-0.0225, 0.012]), -STRONG, 0.0, CFG)
    assert not press.twist_first(np.array([-0.0225, -0.012]), -STRONG, 0.0, CFG)


def test_a_wall_search_with_a_strong_twist_shifts_never_back_then_turns() -> None:
    # The contact flips from the +x wall to the -x wall after the first shift: going back is
    # no news (never twice at one place), so across the other axis; then a central contact
    # with the same twist turns A.
    xy0, yaw0 = np.array([0.6, -0.4]), 0.3
    tried = [(xy0.copy(), yaw0)]
    xy, yaw = xy0, yaw0
    for lever, shift, turn in (([0.027, 0.004], [CFG.search_step, 0.0], 0.0),
                               ([-0.027, 0.004], [0.0, CFG.search_step], 0.0),
                               ([0.002, 0.001], [0.0, 0.0], CFG.search_yaw)):
        nxt = press.next_press(xy, yaw, yaw0, np.array(lever), STRONG, tried, 0.0, CFG)
        assert nxt is not None
        np.testing.assert_allclose(nxt[0] - xy, shift, atol=1e-9)
        assert nxt[1] - yaw == pytest.approx(turn)
        tried.append(nxt)
        xy, yaw = nxt
