"""What an endpoint counts: :class:`LinkStats` (plain counters) and :class:`SequenceTracker`, the loss
accounting per (sysid, compid) that reordering and duplicates cannot inflate."""

from __future__ import annotations

from dataclasses import asdict, dataclass

__all__ = ["LinkStats", "SequenceTracker", "MAX_SEQ_STREAMS"]

MAX_SEQ_STREAMS = 256  # loss-accounting table
_SEQ_WINDOW = 128  # backwards seq jumps up to this are reorders/duplicates, not ~255 lost
_GAP_MASK = (1 << (_SEQ_WINDOW + 1)) - 1


@dataclass(slots=True)
class LinkStats:
    """Plain counters of one endpoint (cheap to copy; `snapshot()` returns a dict incl. loss_pct)."""

    tx_msgs: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0  # write errors, full buffers, no peer yet, unpackable messages
    rx_msgs: int = 0  # messages returned to the caller
    rx_bytes: int = 0  # all bytes read, good or bad
    bad_frames: int = 0  # frames failing CRC/length/flags checks, and truncated frames
    unknown_msgs: int = 0  # frames of msg ids unknown to the dialect (dropped)
    signing_rejected: int = 0  # signed frames with a wrong HMAC, replayed or too-old timestamps
    unsigned_rejected: int = 0  # unsigned frames while signing is on (ids not in allow_unsigned)
    lost: int = 0  # sequence-gap loss, robust to reordering and duplicates, summed over streams
    duplicates: int = 0  # repeated (or too-late-to-place) sequence numbers
    reordered: int = 0  # late packets that filled a gap counted as lost before
    last_rx_monotonic: float = 0.0  # time.monotonic() of the last good (authenticated) message, 0 if none
    junk_bytes: int = 0  # bytes skipped while hunting for a frame start (noise)
    peer_rejected: int = 0  # datagrams/connections from addresses outside allowed_peers

    def loss_pct(self) -> float:
        """Percentage of packets lost: lost / (lost + unique received) * 100, 0 when nothing was received."""
        expected = self.lost + self.rx_msgs - self.duplicates
        return 100.0 * self.lost / expected if expected > 0 and self.lost > 0 else 0.0

    def snapshot(self) -> dict:
        d = asdict(self)
        d["loss_pct"] = self.loss_pct()
        return d


class SequenceTracker:
    """Sequence numbers seen per (sysid, compid), feeding ``stats.lost``, ``duplicates``, ``reordered``."""

    def __init__(self, stats: LinkStats) -> None:
        self._stats = stats
        self._seq: dict[tuple[int, int], list[int]] = {}  # (sys, comp) -> [last_seq, gap_bits, rx, lost]

    def __len__(self) -> int:
        """Streams tracked (bounded by MAX_SEQ_STREAMS)."""
        return len(self._seq)

    def track(self, sysid: int, compid: int, seq: int) -> None:
        """Sequence-gap loss per (sysid, compid): forward gaps count as lost, a late packet filling a counted
        gap un-counts it (gap bitmap over the last 128 seqs), other backward jumps are duplicates."""
        key = (sysid, compid)
        s = self._seq.get(key)
        st = self._stats
        if s is None:
            if len(self._seq) >= MAX_SEQ_STREAMS:
                self._seq.pop(next(iter(self._seq)))
            self._seq[key] = [seq, 0, 1, 0]
            return
        s[2] += 1
        d = (seq - s[0]) & 0xFF
        if d == 0:
            st.duplicates += 1
        elif d < _SEQ_WINDOW:
            if d == 1:
                s[1] = (s[1] << 1) & _GAP_MASK
            else:
                # bits 1..d-1 (relative to the new last seq) mark the skipped sequence numbers
                s[1] = ((s[1] << d) | (((1 << (d - 1)) - 1) << 1)) & _GAP_MASK
                st.lost += d - 1
                s[3] += d - 1
            s[0] = seq
        else:
            bit = 1 << (256 - d)
            if s[1] & bit:
                s[1] ^= bit
                st.lost -= 1
                s[3] -= 1
                st.reordered += 1
            else:
                st.duplicates += 1

    def streams(self) -> dict[tuple[int, int], dict[str, int]]:
        """Per (sysid, compid) stream: {'rx': messages, 'lost': sequence-gap loss}."""
        return {k: {"rx": v[2], "lost": v[3]} for k, v in self._seq.items()}
