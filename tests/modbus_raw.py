"""A Modbus TCP client written from the specification (MBAP header + PDU), independent of
pymodbus, for the tests that check what the emulated PLC stores and refuses."""

from __future__ import annotations

import socket
import struct


class RawModbus:
    """A Modbus TCP client written from the specification (MBAP header + PDU), independent of
    pymodbus: returns (function code, payload) or ("exception", code)."""

    def __init__(self, address, unit=1, timeout_s=2.0):
        self.sock = socket.create_connection(address, timeout=timeout_s)
        self.unit, self.tid = unit, 0

    def close(self):
        self.sock.close()

    def request(self, pdu: bytes):
        self.tid = (self.tid + 1) & 0xFFFF
        self.sock.sendall(struct.pack(">HHHB", self.tid, 0, len(pdu) + 1, self.unit) + pdu)
        head = self._recv(7)
        tid, proto, length, _unit = struct.unpack(">HHHB", head)
        assert (tid, proto) == (self.tid, 0)
        body = self._recv(length - 1)
        if body[0] & 0x80:
            return "exception", body[1]
        return body[0], body[1:]

    def _recv(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            part = self.sock.recv(n - len(data))
            if not part:
                raise ConnectionError("closed by the server")
            data += part
        return data

    # one method per function code
    def write_single(self, address, value):  # FC6
        return self.request(struct.pack(">BHH", 6, address, value))

    def write_multiple(self, address, values):  # FC16
        return self.request(struct.pack(f">BHHB{len(values)}H", 16, address, len(values), 2 * len(values), *values))

    def mask_write(self, address, and_mask, or_mask):  # FC22: (old AND and) OR (or AND NOT and)
        return self.request(struct.pack(">BHHH", 22, address, and_mask, or_mask))

    def read_write(self, read_address, read_count, write_address, values):  # FC23
        return self.request(struct.pack(f">BHHHHB{len(values)}H", 23, read_address, read_count, write_address,
                                        len(values), 2 * len(values), *values))

    def read_holding(self, address, count):  # FC3
        fc, payload = self.request(struct.pack(">BHH", 3, address, count))
        assert fc == 3
        return list(struct.unpack(f">{count}H", payload[1:]))


def raw_write(client: RawModbus, fc: int, address: int, value: int):
    if fc == 6:
        return client.write_single(address, value)
    if fc == 16:
        return client.write_multiple(address, [value])
    if fc == 22:
        return client.mask_write(address, 0x0000, value)  # AND 0 clears, OR sets: the result is `value`
    if fc == 23:
        return client.read_write(0, 4, address, [value])
    raise AssertionError(fc)


class StillPlant:
    """A plant that stands still and records what the PLC drives, so an emulated PLC starts in
    milliseconds (no FMU) for tests of the registers and the link rather than of the machine."""

    def __init__(self):
        self.inputs = (0.0, 0.0, False)

    def set_inputs(self, hoist_setpoint_mA, crowd_setpoint_mA, enable=True):
        self.inputs = (hoist_setpoint_mA, crowd_setpoint_mA, enable)

    def step(self):
        return {"hoist_speed_rpm": 0.0, "crowd_speed_rpm": 0.0, "hoist_force_N": 0.0, "crowd_force_N": 0.0}


class FakeDevice:
    """A Modbus TCP device on 127.0.0.1 whose every answer is decided by `answer(unit, pdu)`:
    the response PDU (bytes), None for no answer at all, or "close" to drop the connection.
    Frames MBAP by hand, so it can misbehave in ways a real server will not."""

    def __init__(self, answer, host: str = "127.0.0.1"):
        import threading

        self.answer = answer
        self.requests: list[bytes] = []
        self.srv = socket.socket()
        self.srv.bind((host, 0))
        self.srv.listen(4)
        self.port = self.srv.getsockname()[1]
        self._conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        import threading

        while True:
            try:
                conn, _ = self.srv.accept()
            except OSError:
                return
            self._conns.append(conn)
            threading.Thread(target=self._talk, args=(conn,), daemon=True).start()

    def _talk(self, conn):
        try:
            while True:
                head = conn.recv(7)
                if len(head) < 7:
                    return
                tid, _proto, length, unit = struct.unpack(">HHHB", head)
                pdu = conn.recv(length - 1)
                self.requests.append(pdu)
                out = self.answer(unit, pdu)
                if out == "close":
                    conn.close()
                    return
                if out is not None:
                    conn.sendall(struct.pack(">HHHB", tid, 0, len(out) + 1, unit) + out)
        except OSError:
            return

    def close(self):
        self.srv.close()
        for c in self._conns:
            c.close()
