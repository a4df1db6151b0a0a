"""Write the contract topics to a rosbag2 bag with MCAP storage (pure: no rclpy import).

:class:`BagWriter` wraps the rosbags writer (``Writer(path, version=9,
storage_plugin=StoragePlugin.MCAP)``) with what a recorder of a 1 kHz graph needs:

- **Raw CDR in, raw CDR out.** The recorder hands over the serialized bytes it received; they
  are written unchanged (schemas ``ros2msg``, encoding ``cdr``), so no message is deserialized.
- **Log time = sample time.** The log (and publish) time of each message is its header stamp,
  for ``/clock`` its ``clock`` field: the same run gives the same bag whatever the machine's
  load. ``/diagnostics`` is logged at its header stamp when that lies on the sample clock,
  otherwise at the newest sample time seen (nodes may stamp diagnostics with wall time).
- **Deterministic write order.** Messages of different topics arrive in any order; a small
  reorder buffer keyed by ``(stamp, contract topic order, arrival)`` releases a stamp once every
  expected sample topic (the five records and ``/clock``) has reached it (per-topic watermark,
  each topic being in order from its publisher), however late a topic is. Until every expected
  topic has been seen, stamps older than ``reorder_horizon_s`` behind the newest are released
  (a topic that never comes); a topic silent for ``stall_timeout_s`` of wall time (a dead
  node) stops holding the others back. Chunks close on content only (span in sample time, size
  in bytes), and nothing in the MCAP or in ``metadata.yaml`` depends on the wall clock, so a
  lock-stepped graph gives bit-identical bags.
- **Survives kill -9.** Chunks are closed every ``chunk_span_s`` of sample time (or
  ``chunk_bytes``) and flushed to the OS, so a killed recorder loses at most the open chunk and
  the reorder buffer; :func:`hoist_bags.bag_reader.read_run` streams a truncated file.
- **Flat memory.** Only the open chunk, the reorder buffer and one small index entry per closed
  chunk are held.

Messages go into rosbags' open chunk through :class:`hoist_bags.rosbags_append.McapAppend`
(the same bytes as ``Writer.write``, a fraction of its cost), which also closes chunks earlier
than rosbags' fixed 1 MiB; it refuses a rosbags release whose writer internals differ.
"""

from __future__ import annotations

import heapq
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Tuple

from hoist_msgs_py.cdr import CdrError, cdr_stamp_ns, encode_clock, encode_joint_state
from hoist_msgs_py.contract import (ALL_TOPICS, CLOCK, DEFAULT_NAMESPACE, DIAGNOSTICS,
                                    FUTURE_LIMIT_S, RECORD_TOPICS, QosSpec, Topic,
                                    topics_by_name)
from hoist_bags.rosbags_append import McapAppend, RosbagsReleaseError

#: ``custom_data`` keys the recorder writes into ``metadata.yaml`` (read back by the reader).
LABEL_KEY = 'hoist.label'
NAMESPACE_KEY = 'hoist.namespace'
RECORDER_KEY = 'hoist.recorder'

#: rmw's "infinite" duration as rosbag2 writes it in ``offered_qos_profiles``.
_INFINITE = (9223372036, 854775807)

#: The codec of the records and the clock (re-exported: ``encode_record`` is
#: :func:`hoist_msgs_py.cdr.encode_joint_state`).
encode_record = encode_joint_state


class BagWriteError(RuntimeError):
    """The bag cannot be written (bad output path, bad parameter, rosbags refused)."""


@dataclass(frozen=True)
class WriterParams:
    """Parameters of :class:`BagWriter`.

    Parameters
    ----------
    chunk_span_s : float
        Close (and flush) the open MCAP chunk once it spans this much sample time. Bounds what a
        ``kill -9`` can lose. Must be > 0.
    chunk_bytes : int
        Close the open chunk once it holds this many bytes (>= 4096).
    reorder_horizon_s : float
        While an expected topic has not been seen yet, release a buffered message once it is
        this much sample time older than the newest stamp (>= 0).
    stall_timeout_s : float
        Wall seconds after which a silent expected topic no longer holds the release back
        (> 0).
    max_buffered : int
        Hard cap of the reorder buffer, messages (>= 100): beyond it the oldest are written.
    """

    chunk_span_s: float = 0.1
    chunk_bytes: int = 512 * 1024
    reorder_horizon_s: float = 0.5
    stall_timeout_s: float = 1.0
    max_buffered: int = 200_000

    def __post_init__(self) -> None:
        """Validate once; the error names the parameter and the rule."""
        if not self.chunk_span_s > 0.0:
            raise BagWriteError(f'chunk_span_s must be > 0 s, got {self.chunk_span_s}')
        if int(self.chunk_bytes) < 4096:
            raise BagWriteError(f'chunk_bytes must be >= 4096, got {self.chunk_bytes}')
        if not self.reorder_horizon_s >= 0.0:
            raise BagWriteError(f'reorder_horizon_s must be >= 0 s, got '
                                f'{self.reorder_horizon_s}')
        if not self.stall_timeout_s > 0.0:
            raise BagWriteError(f'stall_timeout_s must be > 0 s, got {self.stall_timeout_s}')
        if int(self.max_buffered) < 100:
            raise BagWriteError(f'max_buffered must be >= 100, got {self.max_buffered}')


#: How far past the newest sample stamp a sample stream's stamp may lie and still be its log
#: time, ns (the contract's limit of a rogue stamp).
FUTURE_SLACK_NS = int(round(FUTURE_LIMIT_S * 1e9))


def check_output_path(path: os.PathLike | str) -> Path:
    """Return ``path`` as a bag directory that may be created, never overwriting data.

    An existing *empty* directory is accepted (it is removed so that rosbags can create it).

    Raises
    ------
    BagWriteError
        If ``path`` is a file, or a directory that is not empty.
    """
    path = Path(path).expanduser()
    if path.is_file() or path.is_symlink() and not path.is_dir():
        raise BagWriteError(f'output {str(path)!r} is an existing file; give a new directory '
                            'name for the bag (refusing to overwrite)')
    if path.is_dir():
        if any(path.iterdir()):
            raise BagWriteError(f'output {str(path)!r} is a directory that is not empty; give '
                                'a new directory name (refusing to overwrite recorded data)')
        path.rmdir()
    if not path.parent.exists():
        path.parent.mkdir(parents=True)
    return path


def header_stamp_ns(data: bytes) -> int:
    """Return the first stamp of a CDR message, ns (:func:`hoist_msgs_py.cdr.cdr_stamp_ns`).

    Raises
    ------
    BagWriteError
        If the buffer is too short to hold a stamp.
    """
    try:
        return cdr_stamp_ns(data)
    except CdrError as exc:
        raise BagWriteError(str(exc)) from None


def qos_profile(spec: QosSpec):  # -> rosbags.interfaces.Qos
    """Return the rosbags ``Qos`` of a contract :class:`QosSpec` (as rosbag2 records it)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    inf = QosTime(*_INFINITE)
    return Qos(history=QosHistory.KEEP_LAST, depth=int(spec.depth),
               reliability=QosReliability[spec.reliability.upper()],
               durability=QosDurability[spec.durability.upper()],
               deadline=inf, lifespan=inf, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=inf, avoid_ros_namespace_conventions=False)


class BagWriter:
    """A rosbag2 MCAP bag of the contract topics, written from raw CDR.

    Use as a context manager, or call :meth:`open` and :meth:`close`.

    Parameters
    ----------
    path : path-like
        Bag directory to create (see :func:`check_output_path`).
    namespace : str
        Graph namespace the relative contract names resolve in.
    topics : iterable of Topic
        The contract topics to record (default: all of ``contract.ALL_TOPICS``).
    label : str, optional
        Label of the run (a controller name, for example), stored in ``custom_data``.
    custom_data : mapping of str to str, optional
        More ``custom_data`` entries (no wall-clock values, to keep bags reproducible).
    params : WriterParams, optional
        Chunking and reordering.
    clock : callable, optional
        Monotonic wall clock in seconds (``time.monotonic``), for the stall timeout only.
    """

    def __init__(self, path: os.PathLike | str, namespace: str = DEFAULT_NAMESPACE,
                 topics: Iterable[Topic] = ALL_TOPICS, label: Optional[str] = None,
                 custom_data: Optional[Mapping[str, str]] = None,
                 params: Optional[WriterParams] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = check_output_path(path)
        self.params = params or WriterParams()
        self.namespace = '/' + namespace.strip('/') if namespace.strip('/') else '/'
        resolved = {t: n for n, t in topics_by_name(self.namespace).items()}
        self.topics: Tuple[Topic, ...] = tuple(t for t in ALL_TOPICS if t in set(topics))
        if not self.topics:
            raise BagWriteError('no contract topic to record')
        self.resolved: Dict[Topic, str] = {t: resolved[t] for t in self.topics}
        # Internal tables are keyed by topic name: str hashes are cached, a frozen
        # dataclass's hash is recomputed over all its fields on every lookup.
        self._order = {t.name: i for i, t in enumerate(ALL_TOPICS)}
        self._expected = frozenset(t.name for t in self.topics
                                   if t in RECORD_TOPICS or t is CLOCK)
        self.custom: Dict[str, str] = {RECORDER_KEY: 'hoist_bags.bag_writer',
                                       NAMESPACE_KEY: self.namespace,
                                       LABEL_KEY: label or self.path.name}
        for key, value in (custom_data or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise BagWriteError(f'custom_data {key!r}: keys and values must be strings')
            self.custom[key] = value
        self.received: Dict[str, int] = {t.name: 0 for t in self.topics}
        self.written: Dict[str, int] = {t.name: 0 for t in self.topics}
        #: Messages whose stamp could not be their log time (unreadable, negative, or more than
        #: :data:`FUTURE_SLACK_NS` ahead of the newest sample): logged at the newest sample
        #: time, their bytes (and so their own stamp) recorded unchanged.
        self.relogged: Dict[str, int] = {t.name: 0 for t in self.topics}
        self.chunks_closed = 0
        self._writer = None
        self._heap: List[Tuple[int, int, int, str, bytes]] = []
        self._seq = 0
        self._watermark: Dict[str, int] = {}
        self._arrival: Dict[str, float] = {}
        self._clock = clock
        self._newest_ns = 0
        self._chunk_start_ns: Optional[int] = None
        self._span_ns = int(round(self.params.chunk_span_s * 1e9))
        self._chunk_bytes = int(self.params.chunk_bytes)
        self._mcap: Optional[McapAppend] = None
        #: Topic name -> the bag's channel id (its rosbags connection).
        self._cids: Dict[str, int] = {}
        self._horizon_ns = int(round(self.params.reorder_horizon_s * 1e9))
        self._closed = False

    # -- life cycle ------------------------------------------------------------------------
    def open(self) -> 'BagWriter':
        """Create the bag directory, the MCAP file and one connection per topic."""
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError
        from rosbags.typesys import Stores, get_typestore

        typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            for key, value in self.custom.items():
                writer.set_custom_data(key, value)
            writer.open()
        except WriterError as err:
            raise BagWriteError(f'cannot create bag {str(self.path)!r}: {err}') from err
        try:
            self._mcap = McapAppend(writer)
        except RosbagsReleaseError as err:
            writer.abort()
            raise BagWriteError(str(err)) from None
        self._writer = writer
        for topic in self.topics:
            self._cids[topic.name] = writer.add_connection(
                self.resolved[topic], topic.msg_type, typestore=typestore,
                serialization_format='cdr', offered_qos_profiles=[qos_profile(topic.qos)]).id
        return self

    def __enter__(self) -> 'BagWriter':
        """Open on entering the context."""
        return self.open()

    def __exit__(self, *exc: object) -> None:
        """Close (summary, index, metadata.yaml) on leaving, even after an error."""
        self.close()

    @property
    def is_open(self) -> bool:
        """Return whether the bag is open for writing."""
        return self._writer is not None and not self._closed

    @property
    def buffered(self) -> int:
        """Return the number of messages waiting in the reorder buffer."""
        return len(self._heap)

    # -- writing ---------------------------------------------------------------------------
    def write(self, topic: Topic, data: bytes) -> None:
        """Queue one serialized message of ``topic`` and write what the reorder buffer releases.

        Parameters
        ----------
        topic : Topic
            A recorded contract topic.
        data : bytes
            The CDR message exactly as received.
        """
        self.write_many(((topic, data),))

    def write_many(self, items: Iterable[Tuple[Topic, bytes]]) -> None:
        """Queue ``(topic, data)`` pairs as :meth:`write` does, then release once.

        The bag is the same as from one :meth:`write` per pair: the reorder buffer writes in
        ``(stamp, topic order, arrival)`` order either way.
        """
        if self._writer is None or self._closed:
            raise BagWriteError(f'bag {str(self.path)!r} is not open')
        now = self._clock()
        queue = self._queue
        for topic, data in items:
            queue(topic, data, now)
        self._release(now)

    def _queue(self, topic: Topic, data: bytes, now: float) -> None:
        name = topic.name
        if name not in self._cids:
            raise BagWriteError(f'topic {name!r} is not recorded in this bag')
        self.received[name] += 1
        # Too short for a stamp: recorded as it came (-1: at the newest sample time).
        stamp = cdr_stamp_ns(data) if len(data) >= 12 else -1
        newest = self._newest_ns
        if topic is DIAGNOSTICS:
            if not 0 <= stamp <= newest + 1_000_000_000:
                stamp = newest
        elif stamp < 0 or (newest > 0 and stamp > newest + FUTURE_SLACK_NS):
            # A rogue stamp (a faulty client's sec = -1, or hours ahead) cannot be a log time
            # (MCAP's is unsigned) nor move the bag's clock: the message is still recorded.
            self.relogged[name] += 1
            stamp = newest
        else:
            if stamp > newest:
                self._newest_ns = stamp
            if name in self._expected:
                self._watermark[name] = stamp
                self._arrival[name] = now
        self._seq += 1
        heapq.heappush(self._heap, (stamp, self._order[name], self._seq, name, data))

    def _release(self, now: float) -> None:
        heap = self._heap
        if len(self._watermark) == len(self._expected):
            oldest = now - self.params.stall_timeout_s
            arrival = self._arrival
            bound = min((w for n, w in self._watermark.items() if arrival[n] > oldest),
                        default=self._newest_ns)
        else:
            bound = self._newest_ns - self._horizon_ns
        cap = self.params.max_buffered
        write = self._write_now
        pop = heapq.heappop
        while heap and (heap[0][0] <= bound or len(heap) > cap):
            stamp, _, _, name, data = pop(heap)
            write(name, stamp, data)

    def _write_now(self, name: str, stamp: int, data: bytes) -> None:
        start = self._chunk_start_ns
        if start is None:
            self._chunk_start_ns = stamp
        elif stamp - start >= self._span_ns:
            self._close_chunk()        # chunks hold whole samples [start, start + span)
            self._chunk_start_ns = stamp
        size = self._mcap.append(self._cids[name], stamp, data)
        self.written[name] += 1
        if size >= self._chunk_bytes:
            self._close_chunk()

    def _close_chunk(self) -> None:
        if self._mcap.close_chunk():
            self.chunks_closed += 1
        self._chunk_start_ns = None

    def flush(self) -> None:
        """Write everything buffered and flush the open chunk to the file."""
        if not self.is_open:
            return
        while self._heap:
            stamp, _, _, name, data = heapq.heappop(self._heap)
            self._write_now(name, stamp, data)
        self._close_chunk()

    def close(self) -> Dict[str, int]:
        """Write the buffer, the summary, the index and ``metadata.yaml``; return the counts.

        Idempotent. Returns ``{topic.name: messages written}``.
        """
        if self._writer is None or self._closed:
            return dict(self.written)
        self._closed = True
        try:
            while self._heap:
                stamp, _, _, name, data = heapq.heappop(self._heap)
                self._write_now(name, stamp, data)
            self._writer.close()
        except BaseException:
            self._writer.abort()
            raise
        return dict(self.written)

    def summary(self) -> str:
        """Return one line per topic: resolved name, received, written (and relogged) counts."""
        return '\n'.join(f'{self.resolved[t]}: received {self.received[t.name]}, written '
                         f'{self.written[t.name]}'
                         + (f', {self.relogged[t.name]} at the newest sample time (bad stamp)'
                            if self.relogged[t.name] else '') for t in self.topics)


def write_run(path: os.PathLike | str, record, namespace: str = DEFAULT_NAMESPACE,
              custom_data: Optional[Mapping[str, str]] = None, clock: bool = True,
              params: Optional[WriterParams] = None) -> Dict[str, int]:
    """Write a :class:`~hoist_bags.run_record.RunRecord` as a bag (an offline run, shared).

    Every channel-record series of ``record`` becomes its topic, plus ``/clock`` at each
    stamp of ``rig/measurement`` (or of the first series) when ``clock`` is true. The label is
    ``record.controller``.

    Returns
    -------
    dict
        ``{topic.name: messages written}``.
    """
    known = {t.name: t for t in RECORD_TOPICS}
    series = [(known[name], s) for name, s in record.series.items() if name in known]
    if not series:
        raise BagWriteError(f'run {record.controller!r} has no channel-record series to write')
    topics = [t for t, _ in series] + ([CLOCK] if clock else [])
    events: List[Tuple[int, int, Topic, int]] = []
    order = {t: i for i, t in enumerate(ALL_TOPICS)}
    for topic, s in series:
        events.extend((int(st), order[topic], topic, i) for i, st in enumerate(s.stamps_ns))
    if clock:
        base = dict(series).get(known['rig/measurement'], series[0][1])
        events.extend((int(st), order[CLOCK], CLOCK, -1) for st in base.stamps_ns)
    events.sort(key=lambda e: (e[0], e[1]))
    by_topic = dict(series)
    with BagWriter(path, namespace=namespace, topics=topics, label=record.controller,
                   custom_data=custom_data, params=params) as writer:
        for stamp, _, topic, i in events:
            if topic is CLOCK:
                writer.write(topic, encode_clock(stamp))
            else:
                writer.write(topic, encode_record(stamp, topic.channel_names,
                                                  by_topic[topic].values[i].tolist()))
    return dict(writer.written)
