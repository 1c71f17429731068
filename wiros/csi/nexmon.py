"""Nexmon-CSI UDP payloads: header parsing, chip-specific CSI word formats, and the bcm4366c0 encoder.

Payload layout (little-endian), after the 8-byte UDP header::

    0   magic   2 bytes 0x1111 (new format) or 4 bytes 0x11111111 (old format, before nexmon PR #256)
    2   rssi    int8 dBm      (new format only)
    3   fc      frame-control byte (new format only)
    4   mac     6 bytes, transmitter address (addr2)
    10  seq     uint16, raw 802.11 sequence-control field (seq << 4 | frag)
    12  csiconf uint16, core / spatial stream (chip-dependent layout)
    14  chanspec uint16 (d11ac)
    16  chip    uint16 (nexmon chip id)
    18  CSI     nfft words of 4 bytes, raw FFT order (word 0 = DC)

CSI word formats:

- bcm4366c0: packed float, real sign bit 29, real magnitude bits 18-28, imag sign 17, imag magnitude 6-16, shared
  exponent bits 0-5 (two's complement).
- bcm4358: packed float with 8 magnitude bits and a 5-bit exponent (real sign 22, real 14-21, imag sign 13, imag 5-12).
- bcm43455c0, bcm4339: int16 real, int16 imag.

Scaling of the float formats: by default ``value = ±m · 2^(e + 23)`` with the signed exponent e. This is bit-for-bit
the WiROS node's scaling (``±m · 2^(E − 41)`` with E read unsigned) for every real capture (all exponents negative),
without its two defects: zero magnitudes decode to 0, not ±1.0, and packets whose exponents straddle −1/0 are not
off by 2^64. ``autoscale=True`` reproduces the nexmon MATLAB reference decoder (per-packet normalisation), which
keeps phase but destroys inter-antenna amplitude ratios: use it only to compare against reference files.

The batch decoder of whole captures is :mod:`wiros.csi.nexmon_batch`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from wiros.csi.channels import Chanspec, decode_chanspec, nfft_for_bw, phy_status_k
from wiros.csi.chips import CHIP_IDS, CHIPS  # noqa: F401  (CHIPS re-exported)
from wiros.csi.errors import BadCoreStream, BadMagic, LengthMismatch, OversizedDatagram, TruncatedDatagram, UnknownChip

HEADER_BYTES = 18
MAX_NFFT = 256
MAX_PAYLOAD_BYTES = HEADER_BYTES + 4 * MAX_NFFT
NEXMON_UDP_PORT = 5500

_FLOAT_FORMAT = {"4366c0": (12, 6), "4358": (9, 5)}   # (nman incl. sign, nexp)
_AUTOSCALE_NBITS = 10
_WIROS_EXP_OFFSET = 23


@lru_cache(maxsize=4096)
def mac_to_str(mac: bytes) -> str:
    return mac.hex(":")


def mac_to_bytes(mac: str) -> bytes:
    parts = mac.split(":")
    if len(parts) != 6:
        raise ValueError(f"bad MAC address {mac!r}")
    return bytes(int(p, 16) for p in parts)


@dataclass(frozen=True, slots=True)
class Datagram:
    """One decoded nexmon datagram: the CSI of one (core, spatial stream) pair of one received frame.

    ``csi`` is complex128 of length nfft in firmware order (index 0 = DC). ``rssi_dbm`` and ``fc`` are ``None`` for
    the old header format, which does not carry them.
    """

    mac: str
    seq: int
    core: int
    nss: int
    chanspec: Chanspec
    chip: str
    rssi_dbm: int | None
    fc: int | None
    csi: np.ndarray
    t: float = 0.0
    src: str = ""

    @property
    def chan(self) -> int:
        return self.chanspec.centre_channel

    @property
    def bw_mhz(self) -> int:
        return self.chanspec.bw_mhz

    @property
    def nfft(self) -> int:
        return self.csi.shape[0]

    @property
    def word_valid(self) -> np.ndarray:
        """False for the CSI words (firmware order) that the firmware overwrote with PHY status."""
        return ~phy_status_mask(self.bw_mhz)


@dataclass(frozen=True, slots=True)
class Header:
    new_format: bool
    rssi_dbm: int | None
    fc: int | None
    mac: bytes
    seq: int
    csiconf: int
    chanspec: Chanspec
    chip_id: int
    nfft: int


def parse_header(payload: bytes | memoryview) -> Header:
    """Parse and validate the 18-byte header; the CSI length must match the chanspec's bandwidth."""
    n = len(payload)
    if n < HEADER_BYTES + 4 * 64:
        raise TruncatedDatagram(f"{n} bytes, shorter than a 20 MHz datagram ({HEADER_BYTES + 256})")
    if n > MAX_PAYLOAD_BYTES:
        raise OversizedDatagram(f"{n} bytes, longer than an 80 MHz datagram ({MAX_PAYLOAD_BYTES})")
    m0, m1, rssi, fc, mac, seq, csiconf, chanspec_raw, chip_id = struct.unpack_from("<BBbB6sHHHH", payload, 0)
    if m0 != 0x11 or m1 != 0x11:
        raise BadMagic(f"magic {m0:02x}{m1:02x}, expected 1111")
    new_format = not (rssi == 0x11 and fc == 0x11)
    chanspec = decode_chanspec(chanspec_raw)
    nfft = chanspec.nfft
    words = (n - HEADER_BYTES) // 4
    if words != nfft or (n - HEADER_BYTES) % 4:
        raise LengthMismatch(f"{n - HEADER_BYTES} CSI bytes, {chanspec.bw_mhz} MHz needs {4 * nfft}")
    return Header(new_format, rssi if new_format else None, fc if new_format else None, mac, seq, csiconf,
                  chanspec, chip_id, nfft)


def chip_name(chip_id: int, override: str | None = None) -> str:
    if override is not None:
        if override not in CHIPS:
            raise UnknownChip(f"chip {override!r} not one of {CHIPS}")
        return override
    try:
        return CHIP_IDS[chip_id]
    except KeyError:
        raise UnknownChip(f"chip id 0x{chip_id:04x} unknown; pass chip= explicitly") from None


def core_stream(csiconf: int, chip: str) -> tuple[int, int]:
    """(core, spatial stream) from csiconf: high byte on bcm4366c0, low six bits on the other chips."""
    value = csiconf >> 8 if chip == "4366c0" else csiconf & 0x3F
    core, nss = value & 0x7, (value >> 3) & 0x7
    if core > 3 or nss > 3:
        raise BadCoreStream(f"csiconf 0x{csiconf:04x}: core {core} / stream {nss} out of range 0..3")
    return core, nss


def unpack_words(words: np.ndarray, chip: str, autoscale: bool = False, *,
                 out: np.ndarray | None = None) -> np.ndarray:
    """Decode CSI words ``(..., nfft)`` uint32 to complex128 (firmware order). Autoscale works per row.

    ``out`` (complex128, the shape of ``words``) receives the result and is returned: callers decoding a long
    capture in chunks reuse one buffer instead of allocating the whole array."""
    words = np.asarray(words, dtype=np.uint32)
    if out is None and chip in _FLOAT_FORMAT and not autoscale:
        return _unpack_float_lut(words, *_FLOAT_FORMAT[chip])
    if out is None:
        return _unpack_words(words, chip, autoscale)
    if out.shape != words.shape or out.dtype != np.complex128 or not out.flags.c_contiguous:
        raise ValueError(f"out is {out.dtype} {out.shape}, needs C-contiguous complex128 {words.shape}")
    if chip in _FLOAT_FORMAT and not autoscale:
        return _unpack_float_lut(words, *_FLOAT_FORMAT[chip], out=out)
    out[...] = _unpack_words(words, chip, autoscale)
    return out


def _unpack_words(words: np.ndarray, chip: str, autoscale: bool) -> np.ndarray:
    if chip in ("43455c0", "4339"):
        pairs = words.view(np.int16).reshape(words.shape + (2,)).astype(np.float64)
        return pairs[..., 0] + 1j * pairs[..., 1]
    nman, nexp = _FLOAT_FORMAT[chip]
    if not autoscale:
        return _unpack_float_lut(words, nman, nexp)
    w = words.astype(np.int64)
    mag_mask = (1 << (nman - 1)) - 1
    exp_mask = (1 << nexp) - 1
    e = w & exp_mask
    e = np.where(e >= (1 << (nexp - 1)), e - (1 << nexp), e)
    re_m = (w >> (nexp + nman)) & mag_mask
    im_m = (w >> nexp) & mag_mask
    re_s = np.where((w >> (nexp + 2 * nman - 1)) & 1, -1.0, 1.0)
    im_s = np.where((w >> (nexp + nman - 1)) & 1, -1.0, 1.0)
    if not autoscale:
        scale = np.ldexp(1.0, e + _WIROS_EXP_OFFSET)
        return re_s * re_m * scale + 1j * (im_s * im_m * scale)
    # nexmon MATLAB reference: shift every word so the largest (exponent + msb) of the packet lands on bit 10;
    # right shifts truncate toward zero and shifts below -nman give zero.
    either = re_m | im_m
    msb = np.where(either > 0, np.floor(np.log2(np.maximum(either, 1))).astype(np.int64), 0)
    top = np.where(either > 0, e + msb, np.iinfo(np.int64).min)
    maxbit = np.max(top, axis=-1, keepdims=True)
    maxbit = np.where(maxbit == np.iinfo(np.int64).min, -(1 << (nexp - 1)), maxbit)
    shift = e + (_AUTOSCALE_NBITS - maxbit)

    def scaled(m: np.ndarray) -> np.ndarray:
        left = m << np.clip(shift, 0, 62)
        right = m >> np.clip(-shift, 0, 62)
        out = np.where(shift >= 0, left, right)
        return np.where(shift < -(nman), 0, out).astype(np.float64)

    return re_s * scaled(re_m) + 1j * (im_s * scaled(im_m))


@lru_cache(maxsize=None)
def _float_table(nman: int, nexp: int) -> np.ndarray:
    """Value of every (exponent, signed magnitude) pair: index ``e_field << nman | sign_and_magnitude``.

    One gather per component replaces shift/mask/ldexp arithmetic (2 MiB for bcm4366c0, 128 KiB for bcm4358)."""
    code = np.arange(1 << nman)
    mag = (code & ((1 << (nman - 1)) - 1)).astype(np.float64)
    signed = np.where(code >> (nman - 1), -mag, mag)
    e = np.arange(1 << nexp)
    e = np.where(e >= (1 << (nexp - 1)), e - (1 << nexp), e)
    table = (np.ldexp(1.0, e + _WIROS_EXP_OFFSET)[:, None] * signed[None, :]).ravel()
    table.setflags(write=False)
    return table


_CHUNK_WORDS = 32768  # keeps the temporaries (512 KiB) in cache: ~2x faster than whole-array passes


def _unpack_float_lut(words: np.ndarray, nman: int, nexp: int, out: np.ndarray | None = None) -> np.ndarray:
    table = _float_table(nman, nexp)
    result = np.empty(np.shape(words), dtype=np.complex128) if out is None else out
    w = np.asarray(words).view(np.int32)
    # one long row when contiguous; else rows of the capture buffer (contiguous within, strided between: a view)
    w = w.reshape(1, -1) if w.flags.c_contiguous else w.reshape(-1, w.shape[-1])
    rows, cols = w.shape
    out2 = result.reshape(rows, cols)  # a view: result is C-contiguous (unpack_words checks a caller's out)
    code_mask, exp_mask = (1 << nman) - 1, (1 << nexp) - 1
    if w.size <= 1024:  # one datagram (the streaming path): plain expressions beat the blocked loop
        exponent = (w & exp_mask) << nman
        out2.real = table[((w >> (nexp + nman)) & code_mask) | exponent]
        out2.imag = table[((w >> nexp) & code_mask) | exponent]
        return result
    out_pairs = out2.view(np.float64).reshape(rows, cols, 2)
    block_rows, block_cols = max(1, _CHUNK_WORDS // cols), min(cols, _CHUNK_WORDS)
    shape = (min(block_rows, rows), block_cols)
    exponent, index, value = np.empty(shape, np.int32), np.empty(shape, np.int32), np.empty(shape)
    for r0 in range(0, rows, block_rows):
        for c0 in range(0, cols, block_cols):
            chunk = w[r0:r0 + block_rows, c0:c0 + block_cols]
            nr, nc = chunk.shape
            e, i, v = exponent[:nr, :nc], index[:nr, :nc], value[:nr, :nc]
            np.left_shift(np.bitwise_and(chunk, exp_mask, out=e), nman, out=e)
            for column, shift in ((0, nexp + nman), (1, nexp)):
                np.bitwise_or(np.bitwise_and(np.right_shift(chunk, shift, out=i), code_mask, out=i), e, out=i)
                np.take(table, i, out=v, mode="clip")  # indices are in range by construction; "raise" copies out
                out_pairs[r0:r0 + nr, c0:c0 + nc, column] = v
    return result


def decode_datagram(payload: bytes | memoryview, *, chip: str | None = None, autoscale: bool = False,
                    t: float = 0.0, src: str = "") -> Datagram:
    """Decode one nexmon UDP payload. Raises a :class:`~wiros.csi.errors.DecodeError` subclass on bad input."""
    h = parse_header(payload)
    name = chip_name(h.chip_id, chip)
    core, nss = core_stream(h.csiconf, name)
    words = np.frombuffer(payload, dtype="<u4", count=h.nfft, offset=HEADER_BYTES)
    csi = unpack_words(words, name, autoscale)
    return Datagram(mac_to_str(h.mac), h.seq, core, nss, h.chanspec, name, h.rssi_dbm, h.fc, csi, t, src)


def phy_status_mask(bw_mhz: int) -> np.ndarray:
    """Boolean mask (firmware order) of the CSI words overwritten with PhyRxStatus, which are not CSI."""
    nfft = nfft_for_bw(bw_mhz)
    mask = np.zeros(nfft, dtype=bool)
    mask[np.asarray(phy_status_k(bw_mhz)) % nfft] = True
    return mask


# ---------------------------------------------------------------------------------------------------------------
# Encoder (bcm4366c0, new header format): the exact inverse of the default decode, used by the virtual router.

def pack_words_4366c0(csi: np.ndarray) -> np.ndarray:
    """Encode complex CSI (firmware order) as bcm4366c0 packed-float words (11-bit magnitudes, per-word exponent).

    ``unpack_words(pack_words_4366c0(x), '4366c0')`` equals ``x`` to within half a magnitude step of each word's
    exponent (relative error ≤ 2^-11 of the word's larger component).
    """
    x = np.asarray(csi, dtype=complex)
    mag_re, mag_im = np.abs(x.real), np.abs(x.imag)
    big = np.maximum(mag_re, mag_im)
    # smallest exponent e with big / 2^(e+23) <= 2047: frexp gives big = f·2^b with f in [0.5, 1)
    fraction, binary_exp = np.frexp(big)
    e = binary_exp - (11 + _WIROS_EXP_OFFSET) + (fraction > 2047.0 / 2048.0)
    e = np.clip(np.where(big > 0, e, -32), -32, 31).astype(np.int32)
    inv_scale = np.ldexp(1.0, -(e + _WIROS_EXP_OFFSET))
    re_m = np.minimum(np.rint(mag_re * inv_scale), 2047).astype(np.int32)
    im_m = np.minimum(np.rint(mag_im * inv_scale), 2047).astype(np.int32)
    w = (np.signbit(x.real) & (re_m > 0)).astype(np.int32) << 29 | re_m << 18
    w |= (np.signbit(x.imag) & (im_m > 0)).astype(np.int32) << 17 | im_m << 6 | (e & 0x3F)
    return w.view(np.uint32)


def encode_datagram_4366c0(csi: np.ndarray, *, mac: str, seq: int, core: int, nss: int, chanspec: int,
                           rssi_dbm: int = -50, fc: int = 0, phy_status: bytes | None = None) -> bytes:
    """A new-format bcm4366c0 payload for one (core, stream); ``phy_status`` (12 bytes) overwrites the status words."""
    words = pack_words_4366c0(csi)
    payload = bytearray(struct.pack("<BBbB6sHHHH", 0x11, 0x11, int(rssi_dbm), fc, mac_to_bytes(mac), seq & 0xFFFF,
                                    ((nss << 3) | core) << 8, chanspec, 0x006A))
    body = bytearray(words.astype("<u4").tobytes())
    if phy_status is not None:
        offset = 4 * (28 if words.size == 64 else 0)
        body[offset:offset + 12] = phy_status[:12].ljust(12, b"\0")
    return bytes(payload + body)
