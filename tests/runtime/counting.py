"""A key ring that counts its signature checks, for the tests that bound them."""

from __future__ import annotations

from cpih_net.wire.signing import KeyRing, Signer


class CountingRing(KeyRing):
    """A key ring that counts signature checks (the expensive step)."""

    def __init__(self, signers: dict[int, Signer]) -> None:
        super().__init__({i: s.public_bytes() for i, s in signers.items()})
        self.checks = 0

    def verify(self, sender: int, signed: bytes, signature: bytes) -> None:
        self.checks += 1
        super().verify(sender, signed, signature)
