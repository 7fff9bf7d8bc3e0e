"""Blackboard keys of one cell cycle, shared by the leaves and the cycle runner (one place, explicit names).

A component's servoing state is not on the blackboard: it lives in its `ServoContext` alone."""

from __future__ import annotations

CYCLE = "/cycle"
APPROACH_OFFSET = f"{CYCLE}/approach_offset_m"  # in-plane 2-vector the runner adds to the approach
APPROACH_START = f"{CYCLE}/approach_start"  # TCP pose above the hole before any correction
SEARCH_START = f"{CYCLE}/search_start"  # TCP pose where the spiral search starts (after servoing)
CYCLE_STARTED_S = f"{CYCLE}/cycle_started_s"  # a board job: cell clock when this component's cycle began
INSERTION_STARTED_S = f"{CYCLE}/insertion_started_s"
SEARCH_STARTED_S = f"{CYCLE}/search_started_s"  # cell clock at the spiral's first attempt
INSERTED_AT = f"{CYCLE}/inserted_at"  # TCP position (m) of the successful attempt
INSERTED_S = f"{CYCLE}/inserted_s"
SEARCH_ENDED_S = f"{CYCLE}/search_ended_s"  # cell clock when the spiral gave up
ATTEMPTS = f"{CYCLE}/attempts"
GRASP_ATTEMPTS = f"{CYCLE}/grasp_attempts"
FAILURE_REASON = f"{CYCLE}/failure_reason"  # the cycle's first cause
FAILURE_FOLLOW_UPS = f"{CYCLE}/failure_follow_ups"  # refusals the cause led to after it (a latched fault's)
FRAMES_SAVED = f"{CYCLE}/frames_saved"
LABEL_ORIGIN = f"{CYCLE}/label_origin"  # TCP position (m, hover height) the collected labels refer to
COLLECTED = f"{CYCLE}/collected_insertion"
SERVO_ITERATIONS = f"{CYCLE}/servo_iterations"
SERVO_REFUSED = f"{CYCLE}/servo_refused"
SEARCH_BUDGET = f"{CYCLE}/search_budget_m"  # after servoing: how far from its start the spiral may look (None: its whole radius)
SEARCH_FINE_RADIUS = f"{CYCLE}/search_fine_radius_m"  # after servoing: out to where it looks at half its tolerance first (None: nowhere)
SEARCH_FALLBACK_START = f"{CYCLE}/search_fallback_start"  # after servoing beyond the labels' reach: where the whole spiral runs if the budget finds nothing
SEARCH_AIM_CHECK = f"{CYCLE}/search_aim_check"  # the look that decided whether a fruitless servoed search beyond the labels' reach ran the whole spiral
MONITOR_VERDICT = f"{CYCLE}/monitor_verdict"  # the drift monitor's figures after this cycle's insertion
LEARNING_FAILURE = f"{CYCLE}/learning_failure"  # why learning failed after a successful insertion
PHASES = f"{CYCLE}/phases"  # the cycle's time split: each timed leaf's jobs on the cell clock (behaviors.base.PhaseSpan)

CYCLE_KEYS_WITH_DEFAULTS: dict[str, object] = {
    APPROACH_OFFSET: None,
    APPROACH_START: None,
    SEARCH_START: None,
    CYCLE_STARTED_S: None,
    INSERTION_STARTED_S: None,
    SEARCH_STARTED_S: None,
    INSERTED_AT: None,
    INSERTED_S: None,
    SEARCH_ENDED_S: None,
    ATTEMPTS: 0,
    GRASP_ATTEMPTS: 0,
    FAILURE_REASON: None,
    FAILURE_FOLLOW_UPS: None,
    FRAMES_SAVED: None,
    LABEL_ORIGIN: None,
    COLLECTED: None,
    SERVO_ITERATIONS: None,
    SERVO_REFUSED: None,
    SEARCH_BUDGET: None,
    SEARCH_FINE_RADIUS: None,
    SEARCH_FALLBACK_START: None,
    SEARCH_AIM_CHECK: None,
    MONITOR_VERDICT: None,
    LEARNING_FAILURE: None,
    PHASES: None,
}

ON_BOARD = "/board/on_board"  # a board job: this component is already in its holes on the board in the fixture


def component_key(key: str, component: str | None) -> str:
    """Where `key` is stored for `component` in a board job's tree (`/led/cycle/attempts`); a
    one-component run keeps the plain key."""
    return key if component is None else f"/{component}{key}"
