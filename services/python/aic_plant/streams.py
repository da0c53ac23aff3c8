"""Seeded random streams, bit for bit as ``src/rng.rs`` (rand_chacha 0.9,
rand_core 0.9): SplitMix64 → ``rand_core``'s PCG32 seed expansion →
ChaCha8, in pure Python, so that a Python plant's links drop and delay the
same packets as ``aic simulate`` does for the same seed."""

from __future__ import annotations

from typing import Sequence

_M32 = 0xFFFF_FFFF
_M64 = 0xFFFF_FFFF_FFFF_FFFF

#: Stream purposes, numbered as ``rng::Stream`` in Rust.
SENSOR_LINK = 1
ACTUATOR_LINK = 2
CONTROLLER_WEIGHTS = 3


def splitmix64(z: int) -> int:
    """The SplitMix64 finaliser of ``src/rng.rs``."""
    z = (z + 0x9E37_79B9_7F4A_7C15) & _M64
    z = ((z ^ (z >> 30)) * 0xBF58_476D_1CE4_E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D0_49BB_1331_11EB) & _M64
    return z ^ (z >> 31)


def stream_seed(seed: int, which: int) -> int:
    """The 64-bit seed of stream ``which`` of the run seeded with ``seed``."""
    return splitmix64(splitmix64(seed & _M64) ^ ((which * 0xD1B5_4A32_D192_ED03) & _M64))


def _pcg32_words(state: int, n: int) -> list[int]:
    """``rand_core``'s ``seed_from_u64`` seed expansion: ``n`` PCG32 outputs,
    each written little-endian into the seed (so each is one key word)."""
    mul, inc = 6364136223846793005, 11634580027462260723
    words = []
    for _ in range(n):
        state = (state * mul + inc) & _M64
        xorshifted = (((state >> 18) ^ state) >> 27) & _M32
        rot = state >> 59
        words.append(((xorshifted >> rot) | (xorshifted << ((32 - rot) & 31))) & _M32)
    return words


def _chacha_blocks(key: Sequence[int], counter: int, blocks: int, double_rounds: int) -> list[int]:
    """``blocks`` consecutive ChaCha blocks from the 64-bit block ``counter``
    (state words 12–13; the nonce, words 14–15, is 0), each 16 words."""
    out: list[int] = []
    for b in range(blocks):
        ctr = (counter + b) & _M64
        s = [0x6170_7865, 0x3320_646E, 0x7962_2D32, 0x6B20_6574, *key, ctr & _M32, ctr >> 32, 0, 0]
        x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12, x13, x14, x15 = s
        for _ in range(double_rounds):
            # Columns.
            x0 = (x0 + x4) & _M32; x12 ^= x0; x12 = ((x12 << 16) | (x12 >> 16)) & _M32  # noqa: E702
            x8 = (x8 + x12) & _M32; x4 ^= x8; x4 = ((x4 << 12) | (x4 >> 20)) & _M32  # noqa: E702
            x0 = (x0 + x4) & _M32; x12 ^= x0; x12 = ((x12 << 8) | (x12 >> 24)) & _M32  # noqa: E702
            x8 = (x8 + x12) & _M32; x4 ^= x8; x4 = ((x4 << 7) | (x4 >> 25)) & _M32  # noqa: E702
            x1 = (x1 + x5) & _M32; x13 ^= x1; x13 = ((x13 << 16) | (x13 >> 16)) & _M32  # noqa: E702
            x9 = (x9 + x13) & _M32; x5 ^= x9; x5 = ((x5 << 12) | (x5 >> 20)) & _M32  # noqa: E702
            x1 = (x1 + x5) & _M32; x13 ^= x1; x13 = ((x13 << 8) | (x13 >> 24)) & _M32  # noqa: E702
            x9 = (x9 + x13) & _M32; x5 ^= x9; x5 = ((x5 << 7) | (x5 >> 25)) & _M32  # noqa: E702
            x2 = (x2 + x6) & _M32; x14 ^= x2; x14 = ((x14 << 16) | (x14 >> 16)) & _M32  # noqa: E702
            x10 = (x10 + x14) & _M32; x6 ^= x10; x6 = ((x6 << 12) | (x6 >> 20)) & _M32  # noqa: E702
            x2 = (x2 + x6) & _M32; x14 ^= x2; x14 = ((x14 << 8) | (x14 >> 24)) & _M32  # noqa: E702
            x10 = (x10 + x14) & _M32; x6 ^= x10; x6 = ((x6 << 7) | (x6 >> 25)) & _M32  # noqa: E702
            x3 = (x3 + x7) & _M32; x15 ^= x3; x15 = ((x15 << 16) | (x15 >> 16)) & _M32  # noqa: E702
            x11 = (x11 + x15) & _M32; x7 ^= x11; x7 = ((x7 << 12) | (x7 >> 20)) & _M32  # noqa: E702
            x3 = (x3 + x7) & _M32; x15 ^= x3; x15 = ((x15 << 8) | (x15 >> 24)) & _M32  # noqa: E702
            x11 = (x11 + x15) & _M32; x7 ^= x11; x7 = ((x7 << 7) | (x7 >> 25)) & _M32  # noqa: E702
            # Diagonals.
            x0 = (x0 + x5) & _M32; x15 ^= x0; x15 = ((x15 << 16) | (x15 >> 16)) & _M32  # noqa: E702
            x10 = (x10 + x15) & _M32; x5 ^= x10; x5 = ((x5 << 12) | (x5 >> 20)) & _M32  # noqa: E702
            x0 = (x0 + x5) & _M32; x15 ^= x0; x15 = ((x15 << 8) | (x15 >> 24)) & _M32  # noqa: E702
            x10 = (x10 + x15) & _M32; x5 ^= x10; x5 = ((x5 << 7) | (x5 >> 25)) & _M32  # noqa: E702
            x1 = (x1 + x6) & _M32; x12 ^= x1; x12 = ((x12 << 16) | (x12 >> 16)) & _M32  # noqa: E702
            x11 = (x11 + x12) & _M32; x6 ^= x11; x6 = ((x6 << 12) | (x6 >> 20)) & _M32  # noqa: E702
            x1 = (x1 + x6) & _M32; x12 ^= x1; x12 = ((x12 << 8) | (x12 >> 24)) & _M32  # noqa: E702
            x11 = (x11 + x12) & _M32; x6 ^= x11; x6 = ((x6 << 7) | (x6 >> 25)) & _M32  # noqa: E702
            x2 = (x2 + x7) & _M32; x13 ^= x2; x13 = ((x13 << 16) | (x13 >> 16)) & _M32  # noqa: E702
            x8 = (x8 + x13) & _M32; x7 ^= x8; x7 = ((x7 << 12) | (x7 >> 20)) & _M32  # noqa: E702
            x2 = (x2 + x7) & _M32; x13 ^= x2; x13 = ((x13 << 8) | (x13 >> 24)) & _M32  # noqa: E702
            x8 = (x8 + x13) & _M32; x7 ^= x8; x7 = ((x7 << 7) | (x7 >> 25)) & _M32  # noqa: E702
            x3 = (x3 + x4) & _M32; x14 ^= x3; x14 = ((x14 << 16) | (x14 >> 16)) & _M32  # noqa: E702
            x9 = (x9 + x14) & _M32; x4 ^= x9; x4 = ((x4 << 12) | (x4 >> 20)) & _M32  # noqa: E702
            x3 = (x3 + x4) & _M32; x14 ^= x3; x14 = ((x14 << 8) | (x14 >> 24)) & _M32  # noqa: E702
            x9 = (x9 + x14) & _M32; x4 ^= x9; x4 = ((x4 << 7) | (x4 >> 25)) & _M32  # noqa: E702
        mixed = (x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12, x13, x14, x15)
        out.extend((m + i) & _M32 for m, i in zip(mixed, s))
    return out


class ChaCha8:
    """``rand_chacha::ChaCha8Rng``: ChaCha with 8 rounds, a 64-bit block
    counter and nonce 0, its output read as little-endian 32-bit words in
    block order, four blocks per refill (rand_core's ``BlockRng`` over 64
    words, whose ``next_u64`` is the next two words, low first)."""

    _BUF_BLOCKS = 4

    def __init__(self, key: Sequence[int]) -> None:
        if len(key) != 8:
            raise ValueError("a ChaCha key is 8 words")
        self._key = [k & _M32 for k in key]
        self._block = 0
        self._results: list[int] = []
        self._index = 0

    @classmethod
    def seed_from_u64(cls, state: int) -> "ChaCha8":
        """``SeedableRng::seed_from_u64``: the key from PCG32 (rand_core 0.9)."""
        return cls(_pcg32_words(state & _M64, 8))

    def _generate(self) -> None:
        self._results = _chacha_blocks(self._key, self._block, self._BUF_BLOCKS, 4)
        self._block = (self._block + self._BUF_BLOCKS) & _M64

    def next_u32(self) -> int:
        """The next 32 random bits."""
        if self._index >= len(self._results):
            self._generate()
            self._index = 0
        value = self._results[self._index]
        self._index += 1
        return value

    def next_u64(self) -> int:
        """The next 64 random bits, as ``BlockRng::next_u64``."""
        n = len(self._results)
        i = self._index
        if i < n - 1:
            self._index += 2
            return self._results[i] | (self._results[i + 1] << 32)
        if i >= n:
            self._generate()
            self._index = 2
            return self._results[0] | (self._results[1] << 32)
        low = self._results[n - 1]
        self._generate()
        self._index = 1
        return low | (self._results[0] << 32)


def stream(seed: int, which: int) -> ChaCha8:
    """The stream ``which`` (``SENSOR_LINK``, ``ACTUATOR_LINK``, …) of the
    run seeded with ``seed``: ``rng::stream`` of the Rust side."""
    return ChaCha8.seed_from_u64(stream_seed(seed, which))


_TWO_POW_M53 = 1.0 / float(1 << 53)


def uniform(bits: int) -> float:
    """64 random bits to a uniform number in [0, 1), 53 bits of precision."""
    return float(bits >> 11) * _TWO_POW_M53
