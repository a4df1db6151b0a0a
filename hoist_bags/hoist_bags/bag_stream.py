"""Read a bag's channel records in batches, with memory bounded whatever the bag's length (pure).

:func:`~hoist_bags.bag_reader.read_run` holds a whole bag in memory (docs/bags.md,
Streaming). :class:`BagStream` yields it as batches of decoded samples instead, each
``{topic name: TopicSeries}`` for a few megabytes of the bag, so that an analysis can
accumulate what it needs and drop the samples:

- MCAP storage (the recorder's, ``ros2 bag record``'s, or a bare or truncated ``.mcap``) is
  walked chunk by chunk with :class:`~hoist_bags.mcap_chunks.McapChunks`; the messages of one
  topic are cut out of the chunks of a batch at once and decoded with
  :func:`hoist_msgs_py.cdr.decode_joint_state_rows` (one codec);
- other storage (sqlite3) goes through :meth:`BagSource.messages` and
  :func:`hoist_msgs_py.cdr.decode_joint_states`, batch by batch.

The bag is checked as :func:`read_run` checks it, with the same warnings when the stream ends
(:meth:`BagStream.finish`): a bag cut short gives a
:class:`~hoist_bags.bag_reader.BagTruncatedWarning`, messages breaking the contract are left
out with a :class:`~hoist_bags.bag_reader.BagSkippedWarning`, and ``meta`` holds the same
keys. Two differences, both because a stream cannot look ahead:

- samples are sorted by stamp within a batch, not over the whole bag (our bags are written in
  stamp order; a ``ros2 bag record`` bag is in receive order, which differs by far less than
  a batch);
- a stamp of another topic is "outside the run" when it lies more than
  :data:`~hoist_bags.bag_reader.ROGUE_STAMP_SLACK_NS` outside the ``rig/measurement``
  stamps seen *so far* (read_run uses those of the whole bag). For ``rig/measurement`` itself
  the test is the same as read_run's.

Memory: one batch (``batch_bytes`` of storage, 16 MB by default, and its decoded samples),
plus, to count the gaps in ``sample_index``, a bitmap of the sample blocks (65 536 samples) that
are not yet complete.
"""

from __future__ import annotations

import warnings
from typing import Any, Callable, Dict, Iterator, List, Optional

import numpy as np

from hoist_bags.bag_reader import (LABEL_KEYS, ROGUE_STAMP_SLACK_NS, BagSkippedWarning,
                                   BagSource, BagTruncatedWarning, _default_label)
from hoist_msgs_py.cdr import decode_joint_state_rows, decode_joint_states
from hoist_msgs_py.channels import Y_K
from hoist_msgs_py.contract import (ALL_TOPICS, CLOCK, DIAGNOSTICS, RECORD_TOPICS,
                                    RIG_MEASUREMENT, SAMPLE_PERIOD_S, Topic)
from hoist_bags.mcap_chunks import MESSAGE_HEADER_BYTES, McapChunks
from hoist_bags.run_record import TopicSeries

__all__ = ['BagStream', 'SampleIndexTally', 'DEFAULT_BATCH_BYTES']

#: Storage bytes per batch.
DEFAULT_BATCH_BYTES = 16 << 20
#: Messages per batch of the non-MCAP path.
_BATCH_MESSAGES = 60_000
_BLOCK = 1 << 16
_FULL = None


class SampleIndexTally:
    """Count the distinct ``sample_index`` values seen, in bounded memory.

    One boolean block per :data:`_BLOCK` indices; a block seen complete is replaced by a
    marker, so a gapless stream holds at most the blocks it is filling.
    """

    def __init__(self) -> None:
        self.blocks: Dict[int, Optional[np.ndarray]] = {}
        self.lo: Optional[int] = None
        self.hi: Optional[int] = None

    def add(self, k: np.ndarray) -> None:
        """Record the indices ``k`` (float or int)."""
        if not k.size:
            return
        k = np.asarray(k).astype(np.int64)
        lo, hi = int(k.min()), int(k.max())
        self.lo = lo if self.lo is None else min(self.lo, lo)
        self.hi = hi if self.hi is None else max(self.hi, hi)
        blk = k // _BLOCK
        for b in np.unique(blk):
            b = int(b)
            if b in self.blocks and self.blocks[b] is _FULL:
                continue
            bits = self.blocks.get(b)
            if bits is None:
                bits = np.zeros(_BLOCK, dtype=bool)
            bits[k[blk == b] - b * _BLOCK] = True
            self.blocks[b] = _FULL if bits.all() else bits

    @property
    def distinct(self) -> int:
        """Return the number of distinct indices seen."""
        return sum(_BLOCK if v is _FULL else int(v.sum()) for v in self.blocks.values())

    @property
    def missing(self) -> int:
        """Return the indices between the lowest and the highest that were never seen."""
        if self.lo is None:
            return 0
        return self.hi - self.lo + 1 - self.distinct

    @property
    def held_blocks(self) -> int:
        """Return the number of incomplete blocks held (each ``_BLOCK`` bytes)."""
        return sum(v is not _FULL for v in self.blocks.values())


class BagStream:
    """The channel records of a bag, batch by batch.

    Parameters
    ----------
    bag_path : path-like
        Bag directory, its ``metadata.yaml`` or an ``.mcap`` file, complete or cut short.
    controller : str, optional
        Label of the run (default as :func:`read_run`).
    namespace : str, optional
        Graph namespace to read if the bag holds several.
    batch_bytes : int
        Storage bytes per batch (MCAP).

    Raises
    ------
    BagError
        If the path is no bag or holds no contract topic.
    """

    def __init__(self, bag_path: Any, controller: Optional[str] = None, *,
                 namespace: Optional[str] = None,
                 batch_bytes: int = DEFAULT_BATCH_BYTES) -> None:
        self.source = BagSource(bag_path, namespace=namespace,
                                topics=[t for t in ALL_TOPICS if t is not DIAGNOSTICS])
        info = self.info = self.source.info
        self.batch_bytes = int(batch_bytes)
        mcaps = [f for f in info.files if f.suffix == '.mcap']
        self._chunks = McapChunks(mcaps) if mcaps and len(mcaps) == len(info.files) else None
        self.controller = controller or next(
            (info.custom[k] for k in LABEL_KEYS if info.custom.get(k)),
            None) or _default_label(info.path)
        self.where = f'{str(info.path)!r}: '
        self._reset()

    def _reset(self) -> None:
        self.counts: Dict[str, int] = {t.name: 0 for t in RECORD_TOPICS if t in self.info.topics}
        if CLOCK in self.info.topics:
            self.counts[CLOCK.name] = 0
        self.skipped: Dict[str, List[str]] = {name: [] for name in self.counts}
        self.n_skipped: Dict[str, int] = {name: 0 for name in self.counts}
        self.tally = SampleIndexTally()
        self.end_ns = -1
        self._y_lo: Optional[int] = None
        self._y_hi: Optional[int] = None

    @property
    def total_bytes(self) -> int:
        """Return the size of the storage files (the progress bar's total)."""
        return sum(f.stat().st_size for f in self.info.files)

    # -- batches ----------------------------------------------------------------------------
    def batches(self, progress: Optional[Callable[[int], None]] = None,
                start_ns: Optional[int] = None, stop_ns: Optional[int] = None,
                tally: bool = True) -> Iterator[Dict[str, TopicSeries]]:
        """Yield ``{topic name: TopicSeries}`` per batch, in storage order.

        Parameters
        ----------
        progress : callable, optional
            Called with the storage bytes read since its last call.
        start_ns, stop_ns : int, optional
            Only samples stamped in ``[start_ns, stop_ns]`` (a second pass over a window:
            chunks outside it are skipped unread when the storage is MCAP).
        tally : bool
            Count messages, skipped messages, gaps and the end stamp for :meth:`finish`
            (the first pass); False for a second pass.
        """
        if tally:
            self._reset()
        raw_iter = (self._mcap_batches(progress, start_ns, stop_ns) if self._chunks
                    else self._source_batches(progress))
        for raw, n_clock in raw_iter:
            if tally and CLOCK.name in self.counts:
                self.counts[CLOCK.name] += n_clock
            out = self._decode(raw, tally)
            if start_ns is not None or stop_ns is not None:
                lo = -np.inf if start_ns is None else start_ns
                hi = np.inf if stop_ns is None else stop_ns
                out = {k: _take(s, (s.stamps_ns >= lo) & (s.stamps_ns <= hi))
                       for k, s in out.items()}
            if out:
                yield out

    def _mcap_batches(self, progress, start_ns, stop_ns):
        by_name = {n: t for t, n in self.info.topics.items()}
        cid_topic: Dict[int, Topic] = {}
        bufs: List[bytes] = []
        offs: Dict[Topic, List[np.ndarray]] = {}
        size = 0

        def emit():
            data = b''.join(bufs)
            raw = {t: _cut(data, np.concatenate(o)) for t, o in offs.items() if t is not CLOCK}
            n_clock = sum(a.size for a in offs.get(CLOCK, []))
            return raw, n_clock

        for chunk in self._chunks.chunks(start_ns, stop_ns, progress):
            for cid, o in chunk.offsets.items():
                topic = cid_topic.get(cid)
                if topic is None:
                    name, schema = self._chunks.channels.get(cid, ('', ''))
                    topic = by_name.get(name)
                    if topic is None or schema != topic.msg_type:
                        continue
                    cid_topic[cid] = topic
                offs.setdefault(topic, []).append(o + size)
            bufs.append(chunk.data)
            size += len(chunk.data)
            if size >= self.batch_bytes:
                yield emit()
                bufs, offs, size = [], {}, 0
        if bufs:
            yield emit()
        self.info.truncated = not self._chunks.complete
        self.info.note = self._chunks.note

    def _source_batches(self, progress):
        raw: Dict[Topic, List[bytes]] = {}
        n, n_clock = 0, 0
        for topic, _, data in self.source.messages():
            if topic is CLOCK:
                n_clock += 1
            else:
                raw.setdefault(topic, []).append(data)
            n += 1
            if n >= _BATCH_MESSAGES:
                yield raw, n_clock
                raw, n, n_clock = {}, 0, 0
        if n:
            yield raw, n_clock
        if progress is not None:
            progress(self.total_bytes)

    def _decode(self, raw: Dict[Topic, Any], tally: bool) -> Dict[str, TopicSeries]:
        out: Dict[str, TopicSeries] = {}
        for topic in RECORD_TOPICS:            # rig/measurement first: it bounds the others
            if topic not in raw:
                continue
            bad: List[str] = []
            datas = raw[topic]
            if isinstance(datas, np.ndarray):
                s = TopicSeries(*decode_joint_state_rows(datas, topic.channel_names, bad))
            else:
                s = TopicSeries(*decode_joint_states(datas, topic.channel_names, bad))
            if len(s) > 1 and np.any(np.diff(s.stamps_ns) < 0):
                order = np.argsort(s.stamps_ns, kind='stable')
                s = TopicSeries(s.stamps_ns[order], s.values[order])
            rogue = self._rogue(topic, s.stamps_ns)
            if rogue is not None and rogue.any():
                bad.extend(f'stamp {int(v)} ns outside the run' for v in s.stamps_ns[rogue])
                s = _take(s, ~rogue)
            if tally:
                self.counts[topic.name] += len(s)
                if bad:
                    if not self.skipped[topic.name]:
                        self.skipped[topic.name].append(f'{self.where}{topic.name}: {bad[0]}')
                    self.n_skipped[topic.name] += len(bad)
                if len(s):
                    self.end_ns = max(self.end_ns, int(s.stamps_ns.max()))
                if topic is RIG_MEASUREMENT:
                    self.tally.add(s.values[:, Y_K])
            if len(s):
                out[topic.name] = s
        return out

    def _rogue(self, topic: Topic, stamps: np.ndarray) -> Optional[np.ndarray]:
        if not stamps.size:
            return None
        if topic is RIG_MEASUREMENT:
            lo, hi = int(stamps.min()), int(stamps.max())
            self._y_lo = lo if self._y_lo is None else min(self._y_lo, lo)
            self._y_hi = hi if self._y_hi is None else max(self._y_hi, hi)
            return stamps < max(self._y_lo, 0) - ROGUE_STAMP_SLACK_NS
        if self._y_lo is None:
            return None
        return ((stamps < max(self._y_lo, 0) - ROGUE_STAMP_SLACK_NS)
                | (stamps > self._y_hi + ROGUE_STAMP_SLACK_NS))

    # -- the end ----------------------------------------------------------------------------
    def finish(self, stacklevel: int = 2) -> Dict[str, Any]:
        """Warn as :func:`read_run` does and return its ``meta`` for the streamed pass."""
        info = self.info
        n_skipped = {k: v for k, v in self.n_skipped.items() if v}
        if n_skipped:
            first = next(v[0] for v in self.skipped.values() if v)
            warnings.warn(BagSkippedWarning(
                f'{str(info.path)!r}: left out {sum(n_skipped.values())} message(s) that break '
                f'the contract ({", ".join(f"{k} {v}" for k, v in n_skipped.items())}); first: '
                f'{first}'), stacklevel=stacklevel)
        if info.truncated:
            total = sum(self.counts.values())
            end_ns = self.end_ns
            end = f'{end_ns * 1e-9:.3f} s (stamp {end_ns} ns)' if end_ns >= 0 else 'its start'
            warnings.warn(BagTruncatedWarning(
                f'{str(info.path)!r} was cut short: recovered {total} messages of the contract '
                f'topics ({", ".join(f"{k} {v}" for k, v in self.counts.items())}); the bag '
                f'ends at {end}. {info.note}'), stacklevel=stacklevel)
        return {'source': 'bag', 'bag': str(info.path), 'namespace': info.namespace,
                'custom_data': dict(info.custom), 'truncated': info.truncated,
                'messages': dict(self.counts), 'end_stamp_ns': self.end_ns,
                'missing_samples': self.tally.missing, 'skipped': n_skipped,
                'dt_s': SAMPLE_PERIOD_S}


def _cut(data: bytes, offs: np.ndarray):
    """Messages at the record offsets ``offs`` of ``data``: a uint8 matrix if all one size."""
    u8 = np.frombuffer(data, dtype=np.uint8)
    lengths = u8[offs[:, None] + np.arange(1, 9)].copy().view('<u8').ravel().astype(np.int64)
    sizes = lengths - (MESSAGE_HEADER_BYTES - 9)
    starts = offs + MESSAGE_HEADER_BYTES
    if sizes.size and np.all(sizes == sizes[0]) and int(starts.max()) + int(sizes[0]) <= u8.size:
        # One gather in C: the rows of a strided view (row i = the bytes from i on).
        size = int(sizes[0])
        windows = np.lib.stride_tricks.as_strided(u8, shape=(u8.size - size + 1, size),
                                                  strides=(1, 1), writeable=False)
        return windows[starts]
    mv = memoryview(data)
    return [bytes(mv[s:s + int(n)]) for s, n in zip(starts.tolist(), sizes.tolist())]


def _take(s: TopicSeries, mask: np.ndarray) -> TopicSeries:
    return TopicSeries(s.stamps_ns[mask], s.values[mask])
