"""Blackboard keys shared by the leaves and the cycle runner (one place, explicit names)."""

from __future__ import annotations

CYCLE = "/cycle"
APPROACH_OFFSET = f"{CYCLE}/approach_offset_m"  # in-plane 2-vector the runner adds to the approach
SEARCH_START = f"{CYCLE}/search_start"  # TCP pose where the insertion started (above the hole)
INSERTION_STARTED_S = f"{CYCLE}/insertion_started_s"
INSERTED_AT = f"{CYCLE}/inserted_at"  # TCP position (m) of the successful attempt
INSERTED_S = f"{CYCLE}/inserted_s"
ATTEMPTS = f"{CYCLE}/attempts"
GRASP_ATTEMPTS = f"{CYCLE}/grasp_attempts"
FAILURE_REASON = f"{CYCLE}/failure_reason"
FRAMES_SAVED = f"{CYCLE}/frames_saved"

CYCLE_KEYS_WITH_DEFAULTS: dict[str, object] = {
    APPROACH_OFFSET: None,
    SEARCH_START: None,
    INSERTION_STARTED_S: None,
    INSERTED_AT: None,
    INSERTED_S: None,
    ATTEMPTS: 0,
    GRASP_ATTEMPTS: 0,
    FAILURE_REASON: None,
    FRAMES_SAVED: None,
}


def servo_enabled_key(component: str) -> str:
    return f"/servo/{component}/enabled"
