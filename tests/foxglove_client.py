#!/usr/bin/env python3
"""A small client of the Foxglove WebSocket protocol (subprotocol
foxglove.sdk.v1), standard library only, for the console's tests.

  foxglove_client.py HOST:PORT CHANNEL [PARAM VALUE]
  foxglove_client.py HOST:PORT --stall SECONDS


Connects, reads serverInfo and the advertised channels, subscribes CHANNEL,
decodes its messages (binary opcode 0x01: subscription id u32 LE, log time
u64 LE, payload) as JSON and checks each against the channel's advertised
JSON Schema (the keywords the schemas use: type, properties, items; any
other keyword is refused, so a schema this checker cannot judge fails).
With PARAM VALUE it gets the parameters, sets PARAM to VALUE (a number, or
a string for mode/profile) and reports what the server answered.
With --stall it subscribes every channel and then reads nothing for
SECONDS (a viewer that hangs). Prints one JSON line of results; exit 0
when every check held.
"""
import base64
import json
import os
import socket
import struct
import sys
import time

SUBPROTOCOL = "foxglove.sdk.v1"


class WebSocket:
    """RFC 6455 client: text and binary frames, masked, no extensions."""

    def __init__(self, host, port, timeout=10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        req = (
            f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
        )
        self.sock.sendall(req.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise RuntimeError("the server closed during the handshake")
            head += chunk
        head, self.buf = head.split(b"\r\n\r\n", 1)
        lines = head.decode(errors="replace").split("\r\n")
        if " 101 " not in lines[0]:
            raise RuntimeError(f"no WebSocket upgrade: {lines[0]}")
        proto = [l.split(":", 1)[1].strip() for l in lines if l.lower().startswith("sec-websocket-protocol:")]
        if proto != [SUBPROTOCOL]:
            raise RuntimeError(f"the server chose subprotocol {proto}, not {SUBPROTOCOL}")

    def _read(self, n):
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise RuntimeError("the server closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv(self):
        """(opcode, payload) of the next whole message."""
        data, first_op = b"", None
        while True:
            b0, b1 = self._read(2)
            op, fin, n = b0 & 0x0F, b0 & 0x80, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask:
                payload = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
            if op == 0x9:  # ping
                self._send(0xA, payload)
                continue
            if op == 0x8:
                raise RuntimeError("the server closed the connection")
            if op != 0:
                first_op = op
            data += payload
            if fin:
                return first_op, data

    def _send(self, op, payload):
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | op])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def send_json(self, obj):
        self._send(0x1, json.dumps(obj).encode())


KEYWORDS = {"type", "properties", "items"}


def check(value, schema, path="$"):
    """Errors of `value` against `schema` (the subset in KEYWORDS)."""
    unknown = set(schema) - KEYWORDS
    if unknown:
        return [f"{path}: schema keyword(s) {sorted(unknown)} not understood"]
    t = schema.get("type")
    kinds = {"object": dict, "array": list, "string": str, "boolean": bool}
    if t == "number":
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
            return [f"{path}: {value!r} is not a number"]
        return []
    if t in kinds and not isinstance(value, kinds[t]):
        return [f"{path}: {type(value).__name__} is not {t}"]
    errors = []
    for k, sub in schema.get("properties", {}).items():
        if k in value:
            errors += check(value[k], sub, f"{path}.{k}")
    if "items" in schema:
        for i, v in enumerate(value):
            errors += check(v, schema["items"], f"{path}[{i}]")
    return errors


def stall(host, port, seconds):
    ws = WebSocket(host, port)
    channels = []
    while not channels:
        op, data = ws.recv()
        if op == 0x1 and json.loads(data).get("op") == "advertise":
            channels = [c["id"] for c in json.loads(data)["channels"]]
    subs = [{"id": i + 1, "channelId": c} for i, c in enumerate(channels)]
    ws.send_json({"op": "subscribe", "subscriptions": subs})
    time.sleep(seconds)
    print(json.dumps({"stalled_s": seconds, "subscribed": len(subs)}))
    return 0


def main():
    if len(sys.argv) == 4 and sys.argv[2] == "--stall":
        host, port = sys.argv[1].rsplit(":", 1)
        return stall(host, int(port), float(sys.argv[3]))
    if len(sys.argv) not in (3, 5):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    host, port = sys.argv[1].rsplit(":", 1)
    channel = sys.argv[2]
    ws = WebSocket(host, int(port))
    out = {"subprotocol": SUBPROTOCOL}
    channels, server_info, statuses, params = {}, None, [], {}
    deadline = time.time() + 10
    while time.time() < deadline and (server_info is None or channel not in channels):
        op, data = ws.recv()
        if op == 0x1:
            msg = json.loads(data)
            if msg.get("op") == "serverInfo":
                server_info = msg
            elif msg.get("op") == "advertise":
                for c in msg["channels"]:
                    channels[c["topic"]] = c
    if server_info is None or channel not in channels:
        print(json.dumps({"error": f"no serverInfo or no channel {channel}; advertised {sorted(channels)}"}))
        return 1
    out["server"] = server_info.get("name")
    out["capabilities"] = server_info.get("capabilities", [])
    out["channels"] = sorted(channels)
    c = channels[channel]
    if c.get("encoding") != "json" or c.get("schemaEncoding") != "jsonschema":
        print(json.dumps({"error": f"channel {channel} is {c.get('encoding')}/{c.get('schemaEncoding')}, not json/jsonschema"}))
        return 1
    schema = json.loads(c["schema"])
    ws.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": c["id"]}]})
    decoded, errors, stamps = 0, [], []
    deadline = time.time() + 5
    while time.time() < deadline and decoded < 50:
        op, data = ws.recv()
        if op == 0x2 and data[0] == 0x01:
            sub, t_ns = struct.unpack_from("<IQ", data, 1)
            if sub != 7:
                errors.append(f"message for subscription {sub}")
                continue
            errors += check(json.loads(data[13:]), schema)
            stamps.append(t_ns)
            decoded += 1
        elif op == 0x1:
            msg = json.loads(data)
            if msg.get("op") == "status":
                statuses.append(msg)
    out["decoded"] = decoded
    out["schema_errors"] = errors[:5]
    ok = decoded > 0 and not errors
    if len(stamps) > 1:
        out["rate_hz"] = round((len(stamps) - 1) / max((stamps[-1] - stamps[0]) * 1e-9, 1e-9), 1)
    if len(sys.argv) == 5:
        name, raw = sys.argv[3], sys.argv[4]
        try:
            value = float(raw)
        except ValueError:
            value = raw
        ws.send_json({"op": "unsubscribe", "subscriptionIds": [7]})
        ws.send_json({"op": "getParameters", "parameterNames": [], "id": "get-1"})
        ws.send_json({"op": "setParameters", "parameters": [{"name": name, "value": value}], "id": "set-1"})
        deadline = time.time() + 10
        while time.time() < deadline and ("set-1" not in params or not statuses):
            op, data = ws.recv()
            if op == 0x1:
                msg = json.loads(data)
                if msg.get("op") == "parameterValues":
                    params[msg.get("id")] = {p["name"]: p.get("value") for p in msg["parameters"]}
                elif msg.get("op") == "status":
                    statuses.append(msg)
        out["parameters_before"] = params.get("get-1")
        out["parameters_after"] = params.get("set-1")
        out["statuses"] = [{"level": s.get("level"), "message": s.get("message")} for s in statuses]
        ok = ok and "get-1" in params and "set-1" in params and bool(statuses)
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
