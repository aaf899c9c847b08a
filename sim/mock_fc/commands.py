"""The mock's MAV_CMD handling, as PX4's MavlinkReceiver answers the commands rotorloc sends:
REQUEST_MESSAGE (one message now), REQUEST_AUTOPILOT_CAPABILITIES (AUTOPILOT_VERSION) and
SET_MESSAGE_INTERVAL (a stream's rate, receiver.py's `message_rate_for_interval`); anything
else is UNSUPPORTED. Every command is acknowledged to its sender."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rotorloc.sim.mock_fc import telemetry as tm
from rotorloc.sim.mock_fc.receiver import message_id_of, message_rate_for_interval

Address = tuple[str, int]


class CommandHandler:
    """COMMAND_LONG / COMMAND_INT for `fc` (a MockFlightController), whose buildable streams
    are the keys of `streams`."""

    def __init__(self, fc: Any, streams: Mapping[str, float]) -> None:
        self.fc = fc
        self.streams = streams

    def _ack(self, cmd: int, result: int, addr: Address, sender: tuple[int, int]) -> None:
        self.fc.send(self.fc.mav.command_ack_encode(cmd, result, 0, 0, sender[0], sender[1]), addr)

    def on_command(self, msg: Any, addr: Address, sender: tuple[int, int]) -> None:
        fc, d = self.fc, self.fc.d
        cmd = int(msg.command)
        fc.stats.commands[cmd] = fc.stats.commands.get(cmd, 0) + 1
        p1 = msg.param1
        if cmd == d.MAV_CMD_REQUEST_MESSAGE:
            fc.stats.requested_messages.append(int(p1))
            reply = self.one_shot(int(p1))
            self._ack(cmd, d.MAV_RESULT_ACCEPTED if reply is not None else d.MAV_RESULT_DENIED, addr, sender)
            if reply is not None:
                fc.send(reply, addr)
        elif cmd == d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, d.MAV_RESULT_ACCEPTED, addr, sender)
            fc.send(tm.autopilot_version(fc.mav, d), addr)
        elif cmd == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = self.set_interval(message_id_of(float(p1)), float(msg.param2))
            self._ack(cmd, d.MAV_RESULT_ACCEPTED if ok else d.MAV_RESULT_FAILED, addr, sender)
        else:
            self._ack(cmd, d.MAV_RESULT_UNSUPPORTED, addr, sender)

    def set_interval(self, msg_id: int | None, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL as PX4 (receiver.py): False → MAV_RESULT_FAILED."""
        name = None if msg_id is None else self._name_of(msg_id)
        if name is None or name not in self.streams:
            return False
        rate = message_rate_for_interval(interval_us, self.fc.config.rates_hz.get(name, 0.0), name)
        if rate is None:
            return False
        self.fc.rates_hz[name] = rate
        return True

    def _name_of(self, msg_id: int) -> str | None:
        cls = self.fc.d.mavlink_map.get(msg_id)
        return None if cls is None else cls.msgname

    def one_shot(self, msg_id: int) -> Any:
        """The message MAV_CMD_REQUEST_MESSAGE asks for, or None (DENIED)."""
        fc, d = self.fc, self.fc.d
        if msg_id == d.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return tm.autopilot_version(fc.mav, d)
        if msg_id == d.MAVLINK_MSG_ID_HOME_POSITION:
            return tm.home_position(fc.mav, fc.clock.fc_time_us())
        name = self._name_of(msg_id)
        if name in self.streams:
            return fc.build_message(name)
        return None
