"""Test helper: python-can's messages as comparable tuples (python-can's readers are the oracle
of the fast log readers)."""

from __future__ import annotations

import can


def message_key(m: can.Message) -> tuple:
    """Every field of a frame a log stores: timestamp, id, flags, DLC and payload bytes."""
    return (
        m.timestamp,
        m.arbitration_id,
        m.is_extended_id,
        m.is_remote_frame,
        m.is_error_frame,
        m.is_fd,
        m.bitrate_switch,
        m.error_state_indicator,
        m.is_rx,
        m.dlc,
        bytes(m.data or b""),
    )
