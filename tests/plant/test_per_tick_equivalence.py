"""The emulator's cheap per-tick paths give the very bits of the straightforward code they replaced.

Each reference below is the former implementation, kept as the definition: the plant
snapshot, the sensor readings, and the feedback frames the node puts on the bus.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from hil.params import N_CHANNELS, RigParameters
from hil.rig.frames import (
    CMD_TIMEOUT_SIGNALS,
    FAILSAFE_SIGNALS,
    FORCE_SIGNALS,
    MODE_SIGNALS,
    NODE_DEGRADED,
    NODE_RUN,
    POSITION_SIGNALS,
    PRESSURE_SIGNALS,
    SPOOL_SIGNALS,
    SUPPLY_LOW_SIGNALS,
    heartbeat_values,
)
from hil.wire.codec import FrameCodec
from plant_emulator.faults import (
    ConstantLoad,
    FaultSet,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
    SilentChannel,
    SineLoad,
    SupplyPressureLoss,
)
from plant_emulator.kernels import CTX_FAIL_SAFE, IO_SUPPLY, OUT_FEEDBACK, OUT_READINGS, feedback_values
from plant_emulator.model import (
    POSITION,
    PRESSURE,
    SPOOL,
    THETA,
    THETA_DOT,
    VELOCITY,
    ChannelMode,
    Plant,
    PlantState,
)
from plant_emulator.node import _RAW_OF_MODE, EmulatorConfig, EmulatorNode
from plant_emulator.sensors import N_SENSORS, Measurement, SensorConfig, SensorModel, SensorSpec, _index


def bits(x: Any) -> bytes:
    return np.asarray(x, dtype=np.float64).tobytes()


def reference_state(plant: Plant) -> PlantState:
    z = plant._z
    return PlantState(
        time_s=plant.time_s,
        theta_rad=float(z[THETA]),
        theta_dot_rad_s=float(z[THETA_DOT]),
        position_m=z[POSITION].copy(),
        velocity_m_s=z[VELOCITY].copy(),
        load_pressure_Pa=z[PRESSURE].copy(),
        spool_m=z[SPOOL].copy(),
        force_N=plant._stiffness * (z[POSITION] - plant._lever * z[THETA]),
        mode=tuple(plant._modes),
        external_torque_Nm=float(plant._inputs[0][N_CHANNELS]),
        supply_pressure_Pa=np.array(plant._supply),
        jammed=plant._jammed,
    )


def reference_measure(model: SensorModel, state: PlantState, t_s: float) -> Measurement:
    true = np.empty(N_SENSORS)
    true[0:3] = state.force_N
    true[3:6] = state.position_m
    true[6:9] = state.load_pressure_Pa
    true[9:12] = state.spool_m
    true[12] = state.theta_rad
    true[13] = state.theta_dot_rad_s
    noise = model._rng.standard_normal(N_SENSORS)
    offset = model._bias + model._drift * t_s
    variance = model._std**2
    stuck_now: set[int] = set()
    for f in model.faults.sensor_faults(t_s):
        i = _index(f.sensor, f.channel)
        if isinstance(f, SensorBias):
            offset[i] += f.bias
        elif isinstance(f, SensorDrift):
            offset[i] += f.rate_per_s * (t_s - f.start_s)
        elif isinstance(f, SensorNoise):
            variance[i] += f.std**2
        elif isinstance(f, SensorStuck):
            stuck_now.add(i)
    reading = true + offset + np.sqrt(variance) * noise
    for i in list(model._stuck):
        if i not in stuck_now:
            del model._stuck[i]
    for i in stuck_now:
        if i not in model._stuck:
            model._stuck[i] = float(reading[i])
        reading[i] = model._stuck[i]
    return Measurement(
        float(t_s),
        reading[0:3].copy(),
        reading[3:6].copy(),
        reading[6:9].copy(),
        reading[9:12].copy(),
        float(reading[12]),
        float(reading[13]),
    )


def reference_feedback(
    codec: FrameCodec, node: EmulatorNode, tick: int, m: Measurement, state: PlantState
) -> list[bytes]:
    """The frames of EmulatorNode._send_feedback as it first was: dicts by signal name, FrameCodec.encode."""
    silent = node.plant.silent_channels()
    nan = math.nan
    frames = []
    for name in [e.name for e in node.tx.entries if e.due(tick)]:
        if name == "FbForce":
            values = {FORCE_SIGNALS[i]: nan if i in silent else float(m.force_N[i]) for i in range(N_CHANNELS)}
            values |= {FAILSAFE_SIGNALS[i]: float(node.fail_safe[i]) for i in range(N_CHANNELS)}
        elif name == "FbPosition":
            values = {POSITION_SIGNALS[i]: nan if i in silent else float(m.position_m[i]) for i in range(N_CHANNELS)}
        elif name == "FbRudder":
            values = {"RudderAngle": m.rudder_angle_rad, "RudderRate": m.rudder_rate_rad_s}
        elif name == "FbPressure":
            values = {PRESSURE_SIGNALS[i]: nan if i in silent else float(m.pressure_Pa[i]) for i in range(N_CHANNELS)}
        elif name == "FbSpoolStatus":
            values = {}
            for i in range(N_CHANNELS):
                values[SPOOL_SIGNALS[i]] = nan if i in silent else float(m.spool_m[i])
                values[MODE_SIGNALS[i]] = float(_RAW_OF_MODE[state.mode[i]])
                values[CMD_TIMEOUT_SIGNALS[i]] = float(node.fail_safe[i])
                values[SUPPLY_LOW_SIGNALS[i]] = float(state.supply_pressure_Pa[i] < node.config.supply_low_Pa)
        elif name == "HeartbeatAct":
            node_state = NODE_DEGRADED if (node.fail_safe.any() or node._fault_code) else NODE_RUN
            values = heartbeat_values("Act", node_state, node._fault_code, codec)
        else:
            continue
        frames.append(bytes(codec.encode_message(name, values, clip=True).data))
    return frames


FAULTS = FaultSet.of(
    SupplyPressureLoss(2, final_pressure_Pa=1e6, ramp_s=0.004, start_s=0.003, end_s=0.03),
    SilentChannel(0, start_s=0.01, end_s=0.02),
    SilentChannel(2, start_s=0.015),
    ConstantLoad(1500.0, start_s=0.005),
    SineLoad(400.0, 50.0, start_s=0.002),
    SensorBias("force", 1, 250.0, start_s=0.004),
    SensorDrift("rudder_angle", None, 0.3, start_s=0.006),
    SensorNoise("pressure", 0, 2e4, start_s=0.008, end_s=0.02),
    SensorStuck("spool", 1, start_s=0.012, end_s=0.018),
    SensorStuck("rudder_rate", None, start_s=0.01),
)
CONFIG = SensorConfig(
    force=SensorSpec(bias=5.0, noise_std=30.0),
    position=SensorSpec(drift_per_s=1e-4),
    rudder_rate=SensorSpec(noise_std=1e-3),
    spool=SensorSpec(bias=-1e-6, noise_std=2e-6),
)


def _currents(k: int) -> np.ndarray:
    return np.array([0.02 * math.sin(0.3 * k), -0.015, 0.03 * math.cos(0.2 * k)])


def test_plant_state_is_the_reference_snapshot() -> None:
    plant = Plant(RigParameters.paper(), faults=FAULTS)
    for k in range(60):
        if k % 7 == 3:
            plant.set_mode(k % 3, [ChannelMode.DAMPING, ChannelMode.OFF, ChannelMode.ACTIVE][k % 3])
        state, ref = plant.state, reference_state(plant)
        for name in PlantState.__dataclass_fields__:
            got, want = getattr(state, name), getattr(ref, name)
            if isinstance(want, np.ndarray):
                assert isinstance(got, np.ndarray) and got.shape == want.shape and bits(got) == bits(want), name
            else:
                assert type(got) is type(want) and got == want, name
        plant.step(_currents(k), 1e-3)


def test_snapshots_are_independent_of_the_plant_and_of_each_other() -> None:
    plant = Plant(RigParameters.paper())
    plant.step(np.array([0.02, 0.01, 0.0]), 1e-3)
    a = plant.state
    before = plant.state_vector()
    a.position_m[:] = 1.0
    a.spool_m[:] = 2.0
    b = plant.state
    np.testing.assert_array_equal(plant.state_vector(), before)
    assert not np.any(b.position_m == 1.0) and not np.any(b.spool_m == 2.0)
    assert not np.any(a.velocity_m_s == 1.0) and not np.any(a.load_pressure_Pa == 2.0)


def test_sensor_readings_are_the_reference_bits() -> None:
    params = RigParameters.paper()
    plant = Plant(params, faults=FAULTS)
    fast, ref = SensorModel(params, CONFIG, 11, faults=FAULTS), SensorModel(params, CONFIG, 11, faults=FAULTS)
    for k in range(40):
        state = plant.state
        got, want = fast.measure(state, plant.time_s), reference_measure(ref, state, plant.time_s)
        for name in Measurement.__dataclass_fields__:
            g, w = getattr(got, name), getattr(want, name)
            assert type(g) is type(w) and bits(g) == bits(w), (k, name)
        plant.step(_currents(k), 1e-3)


@pytest.mark.parametrize("period", [1e-3, 0.02])
def test_feedback_frames_are_the_reference_bytes(period: float) -> None:
    """The node's one-call sample (readings, feedback values) then its frames: the reference readings of
    the plant's snapshot, encoded by the codec from dicts by signal name, byte for byte."""

    class CaptureBus:
        def __init__(self) -> None:
            self.sent: list[bytes] = []

        def send(self, msg: Any, timeout: float | None = None) -> None:
            self.sent.append(bytes(msg.data))

        def recv(self, timeout: float | None = None) -> None:
            return None

    params = RigParameters.paper()
    bus = CaptureBus()
    plant = Plant(params, faults=FAULTS)
    node = EmulatorNode(
        bus,  # type: ignore[arg-type]
        plant,
        SensorModel(params, CONFIG, 3, faults=FAULTS),
        EmulatorConfig(control_period_s=period, supply_low_Pa=8e6),
        log=lambda s: None,
    )
    ref_sensors = SensorModel(params, CONFIG, 3, faults=FAULTS)
    reference = FrameCodec()
    sent_frames = 0
    for tick in range(240 if period < 0.01 else 40):
        # per-channel flags the node itself never sets (it sets all or none): the kernel copies each channel's
        flags = [(tick >> i) & 1 == 1 for i in range(N_CHANNELS)]
        node.fail_safe[:] = flags
        node._ctx[CTX_FAIL_SAFE : CTX_FAIL_SAFE + N_CHANNELS] = flags
        node._failsafe_on = any(flags)
        node._fault_code = (tick // 50) % 3
        if tick % 11 == 5:
            plant.set_mode(tick % 3, [ChannelMode.OFF, ChannelMode.DAMPING, ChannelMode.ACTIVE][tick % 3])
        state = plant.state
        node._sample_now(tick * period, measure=True)
        m = reference_measure(ref_sensors, state, tick * period)
        readings = node._out[OUT_READINGS : OUT_READINGS + N_SENSORS]
        assert bits(readings) == bits(
            np.concatenate(
                [m.force_N, m.position_m, m.pressure_Pa, m.spool_m, [m.rudder_angle_rad, m.rudder_rate_rad_s]]
            )
        ), tick
        if tick % 9 == 4:  # out of range (clipped) and NaN samples
            m = Measurement(
                m.t_s,
                np.array([1e9, -1e9, math.nan]),
                np.array([0.2, math.nan, -0.2]),
                np.array([math.inf, -4e7, 1.0]),
                np.array([math.nan, 0.01, -0.01]),
                3.0,
                math.nan,
            )
            readings[:] = np.concatenate(
                [m.force_N, m.position_m, m.pressure_Pa, m.spool_m, [m.rudder_angle_rad, m.rudder_rate_rad_s]]
            )
            feedback_values(readings, plant._io[IO_SUPPLY : IO_SUPPLY + 3], node._ctx, node._out[OUT_FEEDBACK:])
        node._send_feedback(tick)
        expected = reference_feedback(reference, node, tick, m, state)
        assert bus.sent[sent_frames:] == expected, tick
        sent_frames = len(bus.sent)
        plant.step(_currents(tick), period)
    assert sent_frames > 200 if period < 0.01 else sent_frames > 150
