"""The simulator engine: what each receiver of a scene hears over a time window.

Reception rule: a receiver tuned to (control channel, bw) hears a transmitter iff both use the same *centre*
channel and bandwidth (the chanspec block); everything else is unheard. It never hears itself. Its MAC filter (if
any) passes a transmitter whose first two address bytes match an entry, like the WiROS firmware's hardware filter.

Transmissions: every radio with ``rate_hz > 0`` sends frames at ``t_i = t_0 + i / rate`` (``t_0`` a seeded offset
in the first period), 802.11 sequence-control field ``seq = (i mod 4096) << 4``. Spatial stream n is sent from
antenna n (no spatial mapping); a transmitter sends ``min(n_antennas, nss)`` streams. The same window asked twice
gives identical output, and successive windows tile without gaps or repeats, so the virtual router can stream.

Poses: a radio's *array* pose is its scene pose (static radios) or its robot's trajectory pose plus
``mount_yaw_deg``. Geometry (traced paths) and the clean channel are cached for static pairs. A kidnap
(:meth:`Simulator.teleport`) rewrites the trajectory with :func:`wiros.sim.motion.kidnapped`.

Speed: :meth:`Simulator.frames` and :meth:`Simulator.datagrams` generate all frames of one (transmitter, receiver)
link in a window together, in vectorised passes of up to ``BATCH_FRAMES``: poses and ray tracing for all frame
times at once, one batched channel synthesis, impairments over the batch and one packer call for all datagrams.
Every frame still has its own seeded generator, so a frame does not depend on the window it is generated in.

The values it returns (:class:`~wiros.sim.engine_types.SimFrame`, ``GroundTruth``, ``ScanResult``, ``Tuning``) are
defined in :mod:`wiros.sim.engine_types`.
"""

from __future__ import annotations

import math
from typing import Iterator

import numpy as np

from wiros.convention import local_bearing
from wiros.csi.channels import validate_channel
from wiros.errors import ParameterError
from wiros.sim.channel import PathArrays, PathBatch, channel_chains
from wiros.sim.encoding import DATAGRAM_SPACING_S, encode_frames, mask_bits
from wiros.sim.engine_types import (GroundTruth, ScanResult, SimFrame, Tuning, cached_centre_channel,
                                    cached_subcarrier_frequencies_hz, nfft_half)
from wiros.sim.impairments import ChainOffsets, ImpairmentConfig, Impairments, noise_power_mw
from wiros.sim.motion import OdometryNoise, Trajectory, kidnapped, odometry, trajectory_from_spec
from wiros.sim.multipath import TracedBatch, TracePlan, to_path_batch
from wiros.sim.scene import Radio, Scene

DEFAULT_DURATION_S = 600.0
MAX_FRAMES_PER_CALL = 200_000
BATCH_FRAMES = 16            # frames of one link generated per vectorised pass (bounds the temporaries)
CHANNEL_CACHE_SIZE = 256     # clean channels of static links kept
LOOKAHEAD_S = 0.25           # datagrams(): short streaming windows are generated this far ahead


class Simulator:
    """Channel simulator of one scene. See the module docstring for the rules."""

    def __init__(self, scene: Scene, *, seed: int = 0, config: ImpairmentConfig | None = None,
                 duration_s: float = DEFAULT_DURATION_S, max_order: int = 2) -> None:
        self.scene = scene
        self.seed = int(seed)
        self.config = config or ImpairmentConfig.from_dict(scene.impairments)
        self.impairments = Impairments(self.config, seed)
        self.max_order = int(max_order)
        self.duration_s = float(duration_s)
        self._segs = scene.segments()
        self._radios = {r.id: r for r in scene.radios}
        self._tuning: dict[str, Tuning] = {r.id: Tuning(r.channel, r.bw_mhz) for r in scene.receivers}
        self._tx: dict[str, tuple[float, int, int, int]] = {}   # id -> (rate_hz, control channel, bw, nss)
        for r in scene.radios:
            self._tx[r.id] = (r.rate_hz, r.channel, r.bw_mhz, r.n_antennas)
        self._trajectories: dict[str, Trajectory] = {}
        self._odometry: dict[str, Trajectory] = {}
        for i, r in enumerate(scene.robots):
            rng = np.random.default_rng([self.seed, 7, i])
            self._trajectories[r.id] = trajectory_from_spec(r.trajectory or {"type": "static"}, self.duration_s, rng)
        self._path_cache: dict[tuple, PathArrays] = {}
        self._channel_cache: dict[tuple, np.ndarray] = {}
        self._plan: TracePlan | None = None
        self._ahead: dict[str, tuple] = {}        # receiver -> (state token, t0, t1, datagram groups)
        self._tx_offsets: dict[tuple[str, float], float] = {}

    # radios and poses ------------------------------------------------------------------------------------------
    def radio(self, key: str) -> Radio:
        """A radio by id, rx_id or MAC (raises :class:`~wiros.sim.errors.UnknownNode`)."""
        return self.scene.radio(key)

    def trajectory(self, robot: str) -> Trajectory:
        """Ground-truth base trajectory of a robot."""
        return self._trajectories[self.radio(robot).id]

    def odometry(self, robot: str) -> Trajectory:
        """Wheel odometry of a robot (drifting; seeded, computed once)."""
        r = self.radio(robot)
        if r.id not in self._odometry:
            rng = np.random.default_rng([self.seed, 11, self.scene.robots.index(r)])
            self._odometry[r.id] = odometry(self._trajectories[r.id], OdometryNoise.from_dict(r.odometry), rng)
        return self._odometry[r.id]

    def set_trajectory(self, robot: str, truth: Trajectory, odometry_: Trajectory | None = None) -> None:
        """Replace a robot's ground-truth trajectory (and its odometry; ``None`` = re-derived from the new truth)."""
        r = self.radio(robot)
        if r.id not in self._trajectories:
            raise ParameterError(f"radio {r.id!r} is not a robot")
        t = np.asarray(truth.t, float)
        if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) < 0) or np.asarray(truth.poses).shape != (len(t), 3):
            raise ParameterError("a trajectory needs >= 2 time-ordered samples and (N, 3) poses")
        self._trajectories[r.id] = truth
        self._odometry.pop(r.id, None)
        if odometry_ is not None:
            self._odometry[r.id] = odometry_
        self._ahead.clear()                       # look-ahead batches were synthesised along the old path

    def teleport(self, robot: str, t_s: float, *, pose: tuple[float, float, float] | None = None,
                 to_time_s: float | None = None) -> None:
        """Kidnap ``robot`` at ``t_s``: its truth jumps, its wheel odometry does not see the jump.

        Give exactly one target: ``to_time_s`` resumes along the robot's own trajectory from where it is at that time
        (truth(t) becomes truth(t - t_s + to_time_s) for t >= t_s; e.g. further along a loop), or ``pose``
        (x, y, yaw_rad) where it lands and keeps driving the same relative motion. The odometry keeps integrating
        the new truth's increments except across the jump (seeded like :meth:`odometry`).
        """
        if (pose is None) == (to_time_s is None):
            raise ParameterError("teleport needs exactly one of pose and to_time_s")
        r = self.radio(robot)
        if r.id not in self._trajectories:
            raise ParameterError(f"radio {r.id!r} is not a robot")
        new, odometry_path = kidnapped(self.trajectory(r.id), t_s, pose=pose, to_time_s=to_time_s)
        rng = np.random.default_rng([self.seed, 11, self.scene.robots.index(r)])
        odo = odometry(odometry_path, OdometryNoise.from_dict(r.odometry), rng)
        self.set_trajectory(r.id, new, odo)

    def pose(self, key: str, t: float) -> np.ndarray:
        """Array pose (x, y, yaw_rad) of a radio at time t."""
        r = self.radio(key)
        if r.is_mobile:
            p = self._trajectories[r.id].pose_at(t).copy()
            p[2] = p[2] + math.radians(r.mount_yaw_deg)
            return p
        return np.array([r.pose[0], r.pose[1], math.radians(r.pose[2])])

    # control (used by the virtual router) ----------------------------------------------------------------------
    def tuning(self, receiver: str) -> Tuning:
        r = self.radio(receiver)
        if r.id not in self._tuning:
            raise ParameterError(f"radio {r.id!r} is not a receiver (it has no rx_id)")
        return self._tuning[r.id]

    def tune(self, receiver: str, channel: int, bw_mhz: int, *, core_mask: int = 0xF, nss_mask: int = 0xF,
             mac_filter: tuple[str, ...] = ()) -> Tuning:
        """Tune a receiver (``wl chanspec`` + nexutil CSI parameters)."""
        validate_channel(channel, bw_mhz)
        if not (0 < core_mask <= 0xF and 0 < nss_mask <= 0xF):
            raise ParameterError(f"core/nss masks must be in 1..15, got {core_mask}/{nss_mask}")
        if len(mac_filter) > 4:
            raise ParameterError("at most 4 MAC filter entries")
        r = self.radio(receiver)
        self.tuning(r.id)
        self._tuning[r.id] = Tuning(int(channel), int(bw_mhz), int(core_mask), int(nss_mask),
                                    tuple(m.lower() for m in mac_filter))
        return self._tuning[r.id]

    def set_transmit(self, radio: str, rate_hz: float, *, channel: int | None = None, bw_mhz: int | None = None,
                     nss: int | None = None) -> None:
        """Start (rate > 0) or stop (rate 0) a radio's transmissions (e.g. the router's beacon mode)."""
        r = self.radio(radio)
        old_rate, old_ch, old_bw, old_nss = self._tx[r.id]
        ch = old_ch if channel is None else int(channel)
        bw = old_bw if bw_mhz is None else int(bw_mhz)
        validate_channel(ch, bw)
        if not 0 <= rate_hz <= 1000:
            raise ParameterError(f"rate_hz must be in [0, 1000], got {rate_hz}")
        n = old_nss if nss is None else int(nss)
        if not 1 <= n <= 4:
            raise ParameterError(f"nss must be in 1..4, got {n}")
        self._tx[r.id] = (float(rate_hz), ch, bw, min(n, r.n_antennas))

    def transmit_settings(self, radio: str) -> tuple[float, int, int, int]:
        """(rate_hz, control channel, bw_mhz, n_streams) of a radio."""
        return self._tx[self.radio(radio).id]

    def reset(self, radio: str) -> None:
        """A router reboot: its per-chain offsets are re-drawn and its tuning returns to the scene default."""
        r = self.radio(radio)
        self.impairments.reset(r.id)
        if r.id in self._tuning:
            self._tuning[r.id] = Tuning(r.channel, r.bw_mhz)

    def true_offsets(self, radio: str, channel: int | None = None, bw_mhz: int | None = None) -> ChainOffsets:
        """True per-chain offsets of a radio (default: its current tuning, or its transmit channel)."""
        r = self.radio(radio)
        if channel is None or bw_mhz is None:
            if r.id in self._tuning:
                tun = self._tuning[r.id]
                channel, bw_mhz = tun.channel, tun.bw_mhz
            else:
                channel, bw_mhz = self._tx[r.id][1], self._tx[r.id][2]
        return self.impairments.chain_offsets(r.id, channel, bw_mhz, r.n_antennas)

    # geometry --------------------------------------------------------------------------------------------------
    def _carrier_hz(self, tr: Radio) -> float:
        _, ch, bw, _ = self._tx[tr.id]
        return float(cached_subcarrier_frequencies_hz(cached_centre_channel(ch, bw), bw)[nfft_half(bw)])

    def _poses(self, r: Radio, t: np.ndarray) -> np.ndarray:
        """Array poses (F, 3) of a radio at times ``t`` (F,) (the vectorised :meth:`pose`)."""
        if r.is_mobile:
            p = self._trajectories[r.id].pose_at(t)
            p[:, 2] = p[:, 2] + math.radians(r.mount_yaw_deg)
            return p
        return np.broadcast_to(np.array([r.pose[0], r.pose[1], math.radians(r.pose[2])]), (len(t), 3))

    def _trace(self, tx_xy: np.ndarray, rx_xy: np.ndarray) -> TracedBatch:
        if self._plan is None or self._plan.max_order != self.max_order:
            self._plan = TracePlan(self._segs, self.max_order)
        return self._plan.trace(tx_xy, rx_xy)

    def _path_batch(self, tr: Radio, rr: Radio, t: np.ndarray) -> PathBatch:
        """Paths of the link at every time of ``t`` (one shared row for a static link, traced once and cached)."""
        if not (tr.is_mobile or rr.is_mobile):
            return PathBatch.from_arrays(self.paths(tr.id, rr.id, float(t[0])))
        tp, rp = self._poses(tr, t), self._poses(rr, t)
        traced = self._trace(tp[:, :2], rp[:, :2])
        return to_path_batch(traced, tp[:, 2], rp[:, 2], self._carrier_hz(tr))

    def paths(self, tx: str, rx: str, t: float) -> PathArrays:
        """Propagation paths from ``tx`` to ``rx`` at time t (AoA in rx array frame, AoD in tx array frame)."""
        tr, rr = self.radio(tx), self.radio(rx)
        carrier = self._carrier_hz(tr)
        static = not (tr.is_mobile or rr.is_mobile)
        key = (tr.id, rr.id, carrier)
        if static and key in self._path_cache:
            return self._path_cache[key]
        tp, rp = self.pose(tr.id, t), self.pose(rr.id, t)
        traced = self._trace(tp[None, :2], rp[None, :2])
        pa = to_path_batch(traced, float(tp[2]), float(rp[2]), carrier).frame(0)
        if static:
            self._path_cache[key] = pa
        return pa

    def ground_truth(self, receiver: str, transmitter: str, t: float) -> GroundTruth:
        """True LoS AoA/AoD, poses, distance and all paths of a link at time t."""
        from wiros.sim.multipath import crossing_loss_db

        rp, tp = self.pose(receiver, t), self.pose(transmitter, t)
        return GroundTruth(float(t), rp, tp, float(local_bearing(rp[:2], rp[2], tp[:2])),
                           float(local_bearing(tp[:2], tp[2], rp[:2])), float(np.hypot(*(tp[:2] - rp[:2]))),
                           self.paths(transmitter, receiver, t), crossing_loss_db(tp[:2], rp[:2], self._segs))

    # transmissions and frames ----------------------------------------------------------------------------------
    def _tx_offset(self, radio_id: str, rate: float) -> float:
        got = self._tx_offsets.get((radio_id, rate))
        if got is None:
            rng = np.random.default_rng([self.seed, 13, sum(map(ord, radio_id)), len(radio_id)])
            got = self._tx_offsets[(radio_id, rate)] = float(rng.uniform(0.0, 1.0 / rate))
        return got

    def _index_range(self, radio_id: str, t0: float, t1: float) -> tuple[int, int]:
        """Indices ``i0 <= i < i1`` of a radio's transmissions in [t0, t1)."""
        rate = self._tx[radio_id][0]
        if rate <= 0:
            return 0, 0
        off = self._tx_offset(radio_id, rate)
        i0 = max(0, math.ceil((t0 - off) * rate - 1e-9))
        i1 = max(i0, math.ceil((t1 - off) * rate - 1e-9))
        if i1 - i0 > MAX_FRAMES_PER_CALL:
            raise ParameterError(f"window [{t0}, {t1}) holds {i1 - i0} frames of {radio_id}; ask for shorter windows")
        return i0, i1

    def _schedule(self, radio_id: str, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Times ``t_i = t_0 + i / rate`` and sequence-control fields of a radio's transmissions in [t0, t1)."""
        i0, i1 = self._index_range(radio_id, t0, t1)
        if i1 == i0:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        rate = self._tx[radio_id][0]
        i = np.arange(i0, i1, dtype=np.int64)
        return self._tx_offset(radio_id, rate) + i / rate, (i % 4096) << 4

    def transmissions(self, t0: float, t1: float) -> list[tuple[float, str, int]]:
        """Every transmission ``(t, radio_id, seq)`` with ``t0 <= t < t1``, time-ordered."""
        if not t1 >= t0:
            raise ParameterError(f"bad window [{t0}, {t1})")
        out: list[tuple[float, str, int]] = []
        for rid in self._tx:
            t, seq = self._schedule(rid, t0, t1)
            out.extend(zip(t.tolist(), [rid] * len(t), seq.tolist()))
        out.sort(key=lambda x: (x[0], x[1]))
        return out

    def hears(self, receiver: str, transmitter: str) -> bool:
        """Whether ``receiver`` (in its current tuning) hears ``transmitter`` (in its current transmit settings)."""
        rr, tr = self.radio(receiver), self.radio(transmitter)
        if rr.id == tr.id:
            return False
        tun = self.tuning(rr.id)
        _, ch, bw, _ = self._tx[tr.id]
        if bw != tun.bw_mhz or cached_centre_channel(ch, bw) != tun.centre_channel:
            return False
        if tun.mac_filter:
            return any(tr.mac[:5] == m[:5] for m in tun.mac_filter)
        return True

    def _clean_channels(self, tr: Radio, rr: Radio, t: np.ndarray, tun: Tuning, n_streams: int) -> np.ndarray:
        """Clean chain-major ``H`` (F, n_rx, n_streams, nfft) of a link at times ``t``; (1, ...) for a static link
        (cached)."""
        key = None
        if not (tr.is_mobile or rr.is_mobile):
            key = (tr.id, rr.id, self._carrier_hz(tr), tun.centre_channel, tun.bw_mhz, n_streams)
            got = self._channel_cache.get(key)
            if got is not None:
                return got
        h = channel_chains(self._path_batch(tr, rr, t), rr.array.positions_m, tr.array.positions_m[:n_streams],
                           cached_subcarrier_frequencies_hz(tun.centre_channel, tun.bw_mhz))
        if key is not None:
            if len(self._channel_cache) >= CHANNEL_CACHE_SIZE:
                self._channel_cache.clear()
            h.setflags(write=False)
            self._channel_cache[key] = h
        return h

    def _link_frames(self, rr: Radio, tr: Radio, t: np.ndarray, seq: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Impaired chain-major CSI (F, n_rx, n_streams, nfft), RSSI (F,) and PHY-status bytes (F, 12) or None of the frames
        ``receiver`` records of ``transmitter``'s transmissions at times ``t`` with sequence fields ``seq``."""
        tun = self.tuning(rr.id)
        _, tx_ch, _, n_streams = self._tx[tr.id]
        cc, bw = tun.centre_channel, tun.bw_mhz
        h_clean = self._clean_channels(tr, rr, t, tun, n_streams)
        imp = self.impairments
        rngs = [imp.frame_rng(rr.id, tr.id, s, round(ti * 1e6)) for ti, s in zip(t.tolist(), seq.tolist())]
        draws = imp.draw_frames(rngs, (h_clean.shape[3], rr.n_antennas, n_streams))
        rx_off = imp.chain_offsets(rr.id, tun.channel, bw, rr.n_antennas)
        tx_off = imp.chain_offsets(tr.id, tx_ch, bw, tr.n_antennas) if tr.n_antennas > 1 else None
        h, p_mw = imp.apply_batch(h_clean, tx_power_dbm=tr.tx_power_dbm, noise_figure_db=rr.noise_figure_db,
                                  rx_offsets=rx_off, tx_offsets=tx_off, centre_channel=cc, bw_mhz=bw, t=t,
                                  draws=draws)
        rssi = imp.rssi_from_draws(p_mw, draws.rssi_z)
        status = None
        if self.config.phy_status:
            status = imp.phy_status_from_draws(draws.phy_status, rssi)
            imp.overwrite_phy_status_batch(h, bw, status)
        return h, rssi, status

    def _heard_batches(self, receiver: str, t0: float, t1: float) -> Iterator[tuple]:
        """``(transmitter, t, seq, csi, rssi, status)`` chunks of every heard transmitter in [t0, t1)."""
        if not t1 >= t0:
            raise ParameterError(f"bad window [{t0}, {t1})")
        rr = self.radio(receiver)
        for rid in self._tx:
            if not self.hears(rr.id, rid):
                continue
            tr = self._radios[rid]
            t, seq = self._schedule(rid, t0, t1)
            for s in range(0, len(t), BATCH_FRAMES):
                tc, sc = t[s:s + BATCH_FRAMES], seq[s:s + BATCH_FRAMES]
                yield (tr, tc, sc) + self._link_frames(rr, tr, tc, sc)

    def frame(self, receiver: str, transmitter: str, t: float, seq: int = 0) -> SimFrame:
        """The frame ``receiver`` records of one transmission of ``transmitter`` at time t (no tuning check)."""
        rr, tr = self.radio(receiver), self.radio(transmitter)
        h, rssi, status = self._link_frames(rr, tr, np.array([float(t)]), np.array([int(seq)]))
        tun = self.tuning(rr.id)
        csi = np.ascontiguousarray(h[0].transpose(2, 0, 1))
        return SimFrame(float(t), rr.rx_id or rr.id, tr.id, tr.mac, csi, int(rssi[0]), int(seq), tun.centre_channel,
                        tun.bw_mhz, tun.chanspec, None if status is None else status[0].tobytes())

    def frames(self, receiver: str, t0: float, t1: float) -> list[SimFrame]:
        """Every frame ``receiver`` hears with ``t0 <= t < t1`` in its current tuning, time-ordered.

        All frames of one transmitter are generated together (see :meth:`_link_frames`); each frame's ``csi`` is a
        (contiguous) view into its batch."""
        rr = self.radio(receiver)
        tun = self.tuning(rr.id)
        rx_name = rr.rx_id or rr.id
        out: list[SimFrame] = []
        n_tx = 0
        for tr, t, seq, h, rssi, status in self._heard_batches(rr.id, t0, t1):
            n_tx += 1
            h = np.ascontiguousarray(h.transpose(0, 3, 1, 2))                     # (F, nfft, n_rx, n_streams)
            st = [None] * len(t) if status is None else [row.tobytes() for row in status]
            out.extend(SimFrame(ti, rx_name, tr.id, tr.mac, h[i], ri, si, tun.centre_channel, tun.bw_mhz,
                                tun.chanspec, st[i])
                       for i, (ti, ri, si) in enumerate(zip(t.tolist(), rssi.tolist(), seq.tolist())))
        if n_tx > 1:
            out.sort(key=lambda f: (f.t, f.tx_id))
        return out

    def datagrams(self, receiver: str, t0: float, t1: float) -> list[tuple[float, bytes]]:
        """Nexmon payloads ``(t, payload)`` that ``receiver``'s router emits for frames in ``[t0, t1)``: the frames
        in time order, each as its (core, stream) datagrams ``DATAGRAM_SPACING_S`` apart.

        Streaming: a window shorter than ``LOOKAHEAD_S`` is generated ``LOOKAHEAD_S`` ahead, and the following
        windows are served from that batch while nothing that shapes the frames changed (the receiver's tuning, any
        transmit settings, an impairment reset). The output is the same as generating each window on its own."""
        rr = self.radio(receiver)
        tun = self.tuning(rr.id)
        if not t1 >= t0:
            raise ParameterError(f"bad window [{t0}, {t1})")
        if t1 - t0 >= LOOKAHEAD_S:
            self._ahead.pop(rr.id, None)
            return self._serve(self._datagram_groups(rr, tun, t0, t1), t0, t1)
        token = (tun, tuple(self._tx.items()), self.impairments.generation, self.max_order)
        ahead = self._ahead.get(rr.id)
        if ahead is None or ahead[0] != token or not (ahead[1] <= t0 and t1 <= ahead[2]):
            ahead = self._ahead[rr.id] = (token, t0, t0 + LOOKAHEAD_S,
                                          self._datagram_groups(rr, tun, t0, t0 + LOOKAHEAD_S))
        return self._serve(ahead[3], t0, t1)

    def _serve(self, groups: dict[str, tuple[int, list]], t0: float, t1: float) -> list[tuple[float, bytes]]:
        """The datagrams of the frames in [t0, t1) of :meth:`_datagram_groups` output, frames time-ordered."""
        picked: list[tuple[float, str, list[tuple[float, bytes]]]] = []
        for rid, (first, frames) in groups.items():
            i0, i1 = self._index_range(rid, t0, t1)
            picked.extend((t, rid, g) for t, g in frames[max(0, i0 - first):max(0, i1 - first)])
        if len(groups) > 1:
            picked.sort(key=lambda x: (x[0], x[1]))
        return [d for _, _, g in picked for d in g]

    def _datagram_groups(self, rr: Radio, tun: Tuning, t0: float, t1: float
                         ) -> dict[str, tuple[int, list[tuple[float, list[tuple[float, bytes]]]]]]:
        """Per heard transmitter: its first transmission index in [t0, t1) and each frame's ``(t, datagrams)``."""
        cores, streams = mask_bits(tun.core_mask), mask_bits(tun.nss_mask)
        out: dict[str, tuple[int, list]] = {}
        for tr, t, seq, h, rssi, status in self._heard_batches(rr.id, t0, t1):
            if tr.id not in out:
                out[tr.id] = (self._index_range(tr.id, t0, t1)[0], [])
            groups = out[tr.id][1]
            payloads = encode_frames(h, mac=tr.mac, seq=seq, chanspec=tun.chanspec, rssi_dbm=rssi,
                                     phy_status=status, cores=cores, streams=streams)
            nd = len(payloads) // len(t)
            if nd == 0:
                groups.extend((ti, []) for ti in t.tolist())
                continue
            times = (t[:, None] + np.arange(nd) * DATAGRAM_SPACING_S).tolist()
            groups.extend((ti[0], list(zip(ti, payloads[i * nd:(i + 1) * nd]))) for i, ti in enumerate(times))
        return out

    def scan(self, receiver: str, t: float = 0.0) -> list[ScanResult]:
        """Access points ``receiver`` can see, strongest first (RSSI from the traced channel, 20 MHz beacons)."""
        rr = self.radio(receiver)
        noise_dbm = 10 * math.log10(noise_power_mw(20, rr.noise_figure_db))
        out = []
        for ap in self.scene.aps:
            if ap.id == rr.id:
                continue
            pa = self.paths(ap.id, rr.id, t)
            p_mw = 10 ** (ap.tx_power_dbm / 10) * float(np.sum(np.abs(pa.gain) ** 2)) if len(pa) else 0.0
            rssi = int(round(10 * math.log10(max(p_mw, 1e-30))))
            if rssi < noise_dbm + 3:
                continue
            _, ch, bw, _ = self._tx[ap.id]
            out.append(ScanResult(ap.ssid, ap.mac, rssi, int(round(noise_dbm)), ch, bw))
        return sorted(out, key=lambda s: -s.rssi_dbm)


__all__ = ["Simulator"]
