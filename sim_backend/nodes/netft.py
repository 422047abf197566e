"""The emulated ATI Net F/T: answers requests on its base id with the plant's contact force in
counts, honours the bias command, counts samples and reports status bits."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hman_driver.codecs.netft import OP_BIAS, OP_LONG, OP_SHORT, NetFtCodec, Wrench
from hman_driver.config.schema import ForceSensorConfig, PlantConfig

_STATUS_SATURATED = 1 << 2
_STATUS_ERROR = 1 << 15


class EmulatedNetFt:
    """One sensor. ``send(can_id, data)`` puts a frame on the bus."""

    def __init__(
        self,
        cfg: ForceSensorConfig,
        plant: PlantConfig,
        rng: np.random.Generator,
        send: Callable[[int, bytes], None],
    ) -> None:
        self.cfg = cfg
        self.codec = NetFtCodec(
            cfg.base_id,
            cfg.counts_per_force,
            cfg.counts_per_torque,
            cfg.long_counts_per_force,
            cfg.long_counts_per_torque,
        )
        self.rng = rng
        self.send = send
        self.noise_f = plant.force_noise_std_n
        self.noise_t = plant.torque_noise_std_nm
        self.raw_bias = (*plant.sensor_bias_n, 0.0, 0.0, 0.0)  # the gauges' offset at power-up
        self.offset = (0.0,) * 6  # what the bias command subtracts
        self.sample = 0
        self.requests = 0
        self.bad_requests = 0
        self.fault = 0  # extra status bits to report (fault injection)
        self._axes = {"normal": cfg.normal_axis, "tangential": cfg.tangential_axis}

    def _raw(self, f_normal: float, f_tangential: float) -> list[float]:
        """Noise-free gauge reading: contact force in sensor axes plus the power-up offset."""
        w = list(self.raw_bias)
        for value, axis in ((f_normal, self._axes["normal"]), (f_tangential, self._axes["tangential"])):
            i = "xyz".index(axis[1])
            w[i] += value if axis[0] == "+" else -value
        return w

    def on_request(self, data: bytes, f_normal: float, f_tangential: float) -> bool:
        """Handle one request frame; returns False (and counts it) if it is malformed."""
        if len(data) < 1 or data[0] not in (OP_LONG, OP_SHORT, OP_BIAS):
            self.bad_requests += 1
            return False
        op = data[0]
        raw = self._raw(f_normal, f_tangential)
        if op == OP_BIAS:
            self.offset = tuple(raw)
            return True
        self.requests += 1
        self.sample = (self.sample + 1) & 0xFFFFFFFF
        n = self.rng.standard_normal(6).tolist()  # floats: numpy scalars make the arithmetic and round() slow
        nf, nt = self.noise_f, self.noise_t
        v = [raw[i] - self.offset[i] + (nf if i < 3 else nt) * n[i] for i in range(6)]
        w = Wrench(v[0], v[1], v[2], v[3], v[4], v[5], self.fault, self.sample)
        if self.codec.saturated(w):
            w = Wrench(*v, self.fault | _STATUS_SATURATED | _STATUS_ERROR, self.sample)
        base = self.cfg.base_id
        if op == OP_SHORT:
            a, b = self.codec.encode_short(w)
            self.send(base + 5, a)
            self.send(base + 6, b)
        else:
            for k, frame in enumerate(self.codec.encode_long(w), start=1):
                self.send(base + k, frame)
        return True
