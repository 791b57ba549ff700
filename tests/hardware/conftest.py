"""Fixtures for the hardware tests: emulated boards on pseudo-terminals, short timeouts."""

from __future__ import annotations

import pytest

from hardware.config import load_board_map
from hardware.emulator import EmulatorBank

# Short timeouts keep fault tests fast (the protocol's 6 s ACK timeout is the default).
ACK_TIMEOUT = 0.5     # s


def short_timeouts(board_map, ack_timeout: float = ACK_TIMEOUT):
    return board_map.with_timeouts(ack_timeout, done_timeout=2.0, poll_interval=0.01)


@pytest.fixture
def board_map(geometry):
    return short_timeouts(load_board_map(n_tips=geometry.n_tips))


@pytest.fixture
def bank(board_map, array_config):
    with EmulatorBank(ids=board_map.ids, time_constant=array_config.servo_time_constant,
                      initial=array_config.neutral_extension) as b:
        yield b


@pytest.fixture
def array(bank, board_map, geometry):
    from hardware.array import HardwareArray

    arr = HardwareArray.connect(geometry, board_map, paths=list(bank.devices.values()))
    yield arr
    arr.close()
