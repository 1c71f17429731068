"""Profile and channel images with numpy only (no matplotlib in the node's hot path).

- :func:`render_profile`: a bearing(-range) profile -> RGB uint8 image. Rows index range (row 0 = the first range
  bin), columns index angle (column 0 = the first θ); a 1-D AoA profile is one row. Power is shown in dB over
  ``dynamic_range_db`` below the peak.
- :func:`render_mag_phase`: CSI magnitude (dB) and phase per subcarrier. Columns are subcarriers; the top half has
  one band of ``band_px`` rows per (rx, tx) chain pair for the magnitude, the bottom half the same bands for the
  phase (cyclic colour map over −π..π).
"""

from __future__ import annotations

import numpy as np

from wiros.bearing.types import Profile

# anchor colours of a perceptual dark-to-bright map (magma-like) and a cyclic map for phase
_SEQ_ANCHORS = np.array([[0, 0, 4], [40, 11, 84], [101, 21, 110], [159, 42, 99], [212, 72, 66], [245, 125, 21],
                         [250, 193, 39], [252, 253, 191]], float)
_CYC_ANCHORS = np.array([[30, 30, 160], [200, 40, 200], [230, 80, 40], [240, 220, 60], [60, 190, 90],
                         [30, 30, 160]], float)


def _lut(anchors: np.ndarray, n: int = 256) -> np.ndarray:
    x = np.linspace(0.0, 1.0, anchors.shape[0])
    s = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(s, x, anchors[:, c]) for c in range(3)], axis=1).round().astype(np.uint8)


SEQUENTIAL_LUT = _lut(_SEQ_ANCHORS)
CYCLIC_LUT = _lut(_CYC_ANCHORS)


def _to_index(values01: np.ndarray) -> np.ndarray:
    v = np.nan_to_num(values01, nan=0.0, posinf=1.0, neginf=0.0)
    return np.clip(np.rint(v * 255.0), 0, 255).astype(np.uint8)


def render_profile(profile: Profile, dynamic_range_db: float = 30.0) -> np.ndarray:
    """RGB uint8 image (n_range or 1, n_theta, 3) of a profile (see the module docstring)."""
    p = np.asarray(profile.power, float)
    p = p[:, None] if p.ndim == 1 else p
    img = p.T                                                        # (n_range, n_theta)
    top = float(np.max(img)) if img.size and np.isfinite(img).any() else 0.0
    if top <= 0:
        return SEQUENTIAL_LUT[np.zeros(img.shape, np.uint8)]
    db = 10.0 * np.log10(np.maximum(img / top, 1e-30))
    return SEQUENTIAL_LUT[_to_index(1.0 + db / dynamic_range_db)]


def render_mag_phase(csi: np.ndarray, band_px: int = 4, dynamic_range_db: float = 40.0) -> np.ndarray:
    """RGB uint8 image (2·n_rx·n_tx·band_px, n_sub, 3) of CSI (n_sub, n_rx, n_tx) magnitude and phase."""
    h = np.asarray(csi)
    n_sub = h.shape[0]
    pairs = h.reshape(n_sub, -1).T                                   # (n_rx·n_tx, n_sub), rx-major
    mag = np.abs(pairs)
    top = float(mag.max()) if mag.size else 0.0
    db = 20.0 * np.log10(np.maximum(mag / top, 1e-30)) if top > 0 else np.full(mag.shape, -np.inf)
    mag_rgb = SEQUENTIAL_LUT[_to_index(1.0 + db / dynamic_range_db)]
    phase_rgb = CYCLIC_LUT[_to_index((np.angle(pairs) + np.pi) / (2 * np.pi))]
    both = np.concatenate([mag_rgb, phase_rgb], axis=0)
    return np.repeat(both, max(1, int(band_px)), axis=0)


__all__ = ["CYCLIC_LUT", "SEQUENTIAL_LUT", "render_mag_phase", "render_profile"]
