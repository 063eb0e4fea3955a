"""Writes a simulated pendulum run as a user's own MCAP log, the way a robot's recorder would.

Usage: write_pendulum_log.py ENCODING OUT.mcap TRUTH.json [--faults] [--contact]
                             [--episodes N --steps T] [--swing] [--unwrapped]

ENCODING: json (the Python `mcap` writer with JSON Schemas), ros2 (`mcap-ros2-support`:
sensor_msgs/msg/JointState and std_msgs/msg/Float64MultiArray in CDR), protobuf
(`mcap-protobuf-support`, with message classes this script builds from its own descriptors); for
the error tests, cbor-topic (the commands declared as CBOR), not-json (one state message that
is no JSON), bad-cdr (states declared as ROS 2 JointState in CDR, their bytes too short for
it) and bad-protobuf (states declared as protobuf with a schema that is no FileDescriptorSet). The run: 3 episodes of 40 steps
of gymnasium's Pendulum dynamics (dt 0.05 s) under a seeded smooth random torque (too weak to swing it over the top), separated by
2 s of silence, each released within a quarter turn of rest. The logged angle is what an absolute encoder zeroed at rest reports: gymnasium's
θ (0 upright) measured from the hanging position and wrapped into [−π, π). `/joint_states` carries the state 20 times a second with ±3 ms of jitter on
its log time; `/effort_command` carries each step's torque 5–9 ms after the observation it
answers. `/diagnostics` is declared and never speaks. With --faults the state message of
step 20 of episode 1 is dropped. With --contact (json only) a `/contact` topic carries, with
each state, a boolean contact flag: a home switch that closes while the pendulum is within
0.5 rad of rest; and `/zone` an integer, the side of the swing the pendulum is on (0: more than
0.5 rad to the left of rest, 1: within 0.5 rad, 2: more than 0.5 rad to the right).

With --swing the pendulum swings freely over the top: each episode starts anywhere on the
circle with up to ±3 rad/s, and the motor's seeded random torque (AR(1), up to ±6 N·m, above
the 5 N·m that holding it level takes) drives it round and round. With --unwrapped the joint is
continuous, as `sensor_msgs/msg/JointState.position` of a continuous joint or a multi-turn
encoder reports it: the angle from the hanging position accumulates turns past ±π instead of
being wrapped. The same seed gives the same motion with or without --unwrapped.

TRUTH.json holds what an importer must produce, computed here: per episode the observations
[theta, theta_dot] (and the contact flag as 0/1 and the zone) on the ticks and the torques of the steps, cut as docs/logs.md's alignment rules say.
"""
import json
import math
import random
import sys

from mcap.writer import Writer

DT, G, M, L, MAX_SPEED, MAX_TORQUE = 0.05, 10.0, 1.0, 1.0, 8.0, 2.0
EPISODES, STEPS = 3, 40
MS = 1_000_000


def encoder(th):
    # The angle from the hanging position, wrapped into [-pi, pi).
    return (th - math.pi + math.pi) % (2 * math.pi) - math.pi


def continuous(th):
    # A continuous joint's position from the hanging position: it counts turns.
    return th - math.pi


SWING_TORQUE = 6.0


def step(th, thdot, u, max_torque=MAX_TORQUE):
    # gymnasium's Pendulum-v1 (with --swing, a stronger motor)
    u = min(max(u, -max_torque), max_torque)
    thdot = thdot + (3 * G / (2 * L) * math.sin(th) + 3.0 / (M * L * L) * u) * DT
    thdot = min(max(thdot, -MAX_SPEED), MAX_SPEED)
    return th + thdot * DT, thdot


JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
FLOAT64_MULTI_ARRAY = """std_msgs/MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""


class JsonLog:
    def __init__(self, f, encoding, contact):
        self.w = Writer(f)
        self.w.start(profile="", library="mbrl-tests")
        joint = self.w.register_schema(
            name="JointState", encoding="jsonschema",
            data=json.dumps({"type": "object", "properties": {
                "name": {"type": "array"}, "position": {"type": "array"},
                "velocity": {"type": "array"}}}).encode())
        command = self.w.register_schema(
            name="Float64MultiArray", encoding="jsonschema",
            data=json.dumps({"type": "object", "properties": {"data": {"type": "array"}}}).encode())
        if encoding == "bad-cdr":
            joint = self.w.register_schema(name="sensor_msgs/msg/JointState", encoding="ros2msg",
                                           data=JOINT_STATE.encode())
        if encoding == "bad-protobuf":
            joint = self.w.register_schema(name="mbrl_test.JointState", encoding="protobuf",
                                           data=b"\x0a\xff\xff not a descriptor set")
        self.js = self.w.register_channel(
            topic="/joint_states",
            message_encoding={"bad-cdr": "cdr", "bad-protobuf": "protobuf"}.get(encoding, "json"),
            schema_id=joint)
        self.short = encoding == "bad-cdr"
        self.cmd = self.w.register_channel(
            topic="/effort_command",
            message_encoding="cbor" if encoding == "cbor-topic" else "json", schema_id=command)
        self.w.register_channel(topic="/diagnostics", message_encoding="json", schema_id=0)
        if contact:
            flag = self.w.register_schema(
                name="Bool", encoding="jsonschema",
                data=json.dumps({"type": "object", "properties": {"data": {"type": "boolean"}}}).encode())
            self.contact_channel = self.w.register_channel(
                topic="/contact", message_encoding="json", schema_id=flag)
            count = self.w.register_schema(
                name="UInt8", encoding="jsonschema",
                data=json.dumps({"type": "object", "properties": {"data": {"type": "integer"}}}).encode())
            self.zone_channel = self.w.register_channel(
                topic="/zone", message_encoding="json", schema_id=count)
        self.broken = encoding == "not-json"

    def state(self, t, th, thdot, corrupt):
        data = json.dumps({"name": ["pivot"], "position": [th], "velocity": [thdot]}).encode()
        if self.broken and corrupt:
            data = b"\x93\x01position"
        if self.short:
            data = b"\x00\x01\x00\x00\x05\x00"
        self.w.add_message(self.js, log_time=t, publish_time=t - MS, data=data)

    def contact(self, t, flag, zone):
        self.w.add_message(self.contact_channel, log_time=t, publish_time=t,
                           data=json.dumps({"data": flag}).encode())
        self.w.add_message(self.zone_channel, log_time=t, publish_time=t,
                           data=json.dumps({"data": zone}).encode())

    def command(self, t, u):
        self.w.add_message(self.cmd, log_time=t, publish_time=t, data=json.dumps({"data": [u]}).encode())

    def finish(self):
        self.w.finish()


class Ros2Log:
    def __init__(self, f):
        from mcap_ros2.writer import Writer as Ros2Writer
        self.w = Ros2Writer(f)
        self.js = self.w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        self.cmd = self.w.register_msgdef("std_msgs/msg/Float64MultiArray", FLOAT64_MULTI_ARRAY)

    def state(self, t, th, thdot, corrupt):
        msg = {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base"},
               "name": ["pivot"], "position": [th], "velocity": [thdot], "effort": []}
        self.w.write_message("/joint_states", self.js, msg, log_time=t, publish_time=t - MS)

    def command(self, t, u):
        msg = {"layout": {"dim": [], "data_offset": 0}, "data": [u]}
        self.w.write_message("/effort_command", self.cmd, msg, log_time=t, publish_time=t)

    def finish(self):
        self.w.finish()


class ProtobufLog:
    def __init__(self, f):
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
        from mcap_protobuf.writer import Writer as ProtobufWriter
        F = descriptor_pb2.FieldDescriptorProto
        proto = descriptor_pb2.FileDescriptorProto(name="pendulum_log.proto", package="mbrl_test",
                                                   syntax="proto3")
        joint = proto.message_type.add(name="JointState")
        for i, (name, ty) in enumerate([("name", F.TYPE_STRING), ("position", F.TYPE_DOUBLE),
                                        ("velocity", F.TYPE_DOUBLE)]):
            joint.field.add(name=name, number=i + 1, type=ty, label=F.LABEL_REPEATED)
        command = proto.message_type.add(name="Command")
        command.field.add(name="data", number=1, type=F.TYPE_DOUBLE, label=F.LABEL_REPEATED)
        pool = descriptor_pool.DescriptorPool()
        pool.Add(proto)
        self.JointState = message_factory.GetMessageClass(pool.FindMessageTypeByName("mbrl_test.JointState"))
        self.Command = message_factory.GetMessageClass(pool.FindMessageTypeByName("mbrl_test.Command"))
        self.w = ProtobufWriter(f)

    def state(self, t, th, thdot, corrupt):
        msg = self.JointState(name=["pivot"], position=[th], velocity=[thdot])
        self.w.write_message("/joint_states", msg, log_time=t, publish_time=t - MS)

    def command(self, t, u):
        self.w.write_message("/effort_command", self.Command(data=[u]), log_time=t, publish_time=t)

    def finish(self):
        self.w.finish()


def main(encoding, out, truth_path, faults, contact=False, EPISODES=EPISODES, STEPS=STEPS,
         swing=False, unwrapped=False):
    if encoding not in ("json", "ros2", "protobuf", "cbor-topic", "not-json", "bad-cdr",
                        "bad-protobuf"):
        raise SystemExit(f"unknown encoding {encoding}")
    if contact and encoding != "json":
        raise SystemExit("--contact is written by the json writer only")
    rng = random.Random(7)
    f = open(out, "wb")
    w = {"ros2": Ros2Log, "protobuf": ProtobufLog}.get(encoding)
    w = w(f) if w else JsonLog(f, encoding, contact)
    truth = []
    position = continuous if unwrapped else encoder
    max_torque = SWING_TORQUE if swing else MAX_TORQUE
    t0 = 1_700_000_000_000 * MS
    for e in range(EPISODES):
        # Released within a quarter turn of rest, so that the encoder's wrap point (upright)
        # is rarely crossed.
        if swing:
            th, thdot = math.pi + rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3)
        else:
            th, thdot = math.pi + rng.uniform(-math.pi, math.pi) / 2, rng.uniform(-1, 1)
        start = t0 + e * (STEPS * 50 + 2000) * MS
        u = 0.0
        obs, acts = [], []
        for k in range(STEPS + 1):
            tick = start + k * 50 * MS
            jitter = 0 if k == 0 else rng.randint(-3, 3) * MS
            dropped = faults and e == 1 and k == 20
            flag = abs(encoder(th)) < 0.5
            zone = 1 if flag else (0 if encoder(th) < 0 else 2)
            if not dropped:
                w.state(tick + jitter, position(th), thdot, e == 2 and k == 5)
                if contact:
                    w.contact(tick + jitter, flag, zone)
            o = [position(th), thdot] + ([1.0 if flag else 0.0, float(zone)] if contact else [])
            obs.append(None if dropped else o)
            if k == STEPS:
                break
            if swing:
                u = min(max(0.9 * u + rng.gauss(0, 2.0), -max_torque), max_torque)
            else:
                u = min(max(0.8 * u + rng.gauss(0, 0.4), -MAX_TORQUE), MAX_TORQUE)
            later = rng.randint(5, 9) * MS
            w.command(tick + jitter + later, u)
            acts.append([u])
            th, thdot = step(th, thdot, u, max_torque)
        # Cut where an observation is missing: the step into it is lost, and the next
        # episode starts at the next observation.
        pieces, cur_o, cur_a = [], [], []
        for k, o in enumerate(obs):
            if o is None:
                if cur_o:
                    pieces.append((cur_o, cur_a[:len(cur_o) - 1]))
                cur_o, cur_a = [], []
                continue
            cur_o.append(o)
            if k < STEPS:
                cur_a.append(acts[k])
        if cur_o:
            pieces.append((cur_o, cur_a[:len(cur_o) - 1]))
        for o, a in pieces:
            truth.append({"observations": o, "actions": a})
    w.finish()
    f.close()
    with open(truth_path, "w") as t:
        json.dump({"episodes": truth}, t)


if __name__ == "__main__":
    rest = sys.argv[4:]
    sizes = {k: int(rest[rest.index(f"--{k}") + 1]) for k in ("episodes", "steps") if f"--{k}" in rest}
    main(sys.argv[1], sys.argv[2], sys.argv[3], "--faults" in rest, "--contact" in rest,
         sizes.get("episodes", EPISODES), sizes.get("steps", STEPS), "--swing" in rest,
         "--unwrapped" in rest)
