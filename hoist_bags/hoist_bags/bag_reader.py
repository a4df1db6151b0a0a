"""Read a recorded bag into a :class:`~hoist_bags.run_record.RunRecord` (pure: no rclpy).

:func:`read_run` reads only the contract topics of one graph namespace. It accepts

- a bag directory written by the ``recorder`` (or by ``ros2 bag record`` on a real ROS install:
  the topics are found by their contract suffix and type under ``/hoist`` or any other
  namespace), read with rosbags' ``AnyReader``;
- a bag cut short (recorder killed, disk full: no summary, no ``metadata.yaml``, the file cut in
  the middle of a chunk), or a bare ``.mcap`` file: streamed with mcap's non-seeking
  ``StreamReader`` up to the last complete chunk, with a :class:`BagTruncatedWarning` that says
  how many messages were recovered and at which stamp the bag ends.

Anything that is no bag raises :class:`BagError` naming the path and what is wrong.

Channel records are decoded without deserializing each message: the messages of one topic
share one byte layout (same channel names, same frame id), so after checking that layout on the
first message, stamps and values are cut out of all messages at once with numpy. Messages with
another layout are parsed one by one, and a message whose channel names differ from the
contract raises :class:`BagError`.
"""

from __future__ import annotations

import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

from hoist_msgs_py.cdr import CdrError, decode_joint_states
from hoist_msgs_py.channels import Y_K
from hoist_msgs_py.contract import (ALL_TOPICS, CLOCK, DEFAULT_NAMESPACE, DIAGNOSTICS,
                                    RECORD_TOPICS, RIG_MEASUREMENT, SAMPLE_PERIOD_S, Topic)
from hoist_bags.run_record import RunRecord, TopicSeries

MCAP_MAGIC = b'\x89MCAP0\r\n'
LABEL_KEYS = ('hoist.label', 'hoist.controller')


class BagError(ValueError):
    """A path is not a readable bag of the contract topics; the message says why."""


class BagTruncatedWarning(UserWarning):
    """A bag was cut short; its messages were recovered up to the cut."""


class BagSkippedWarning(UserWarning):
    """Messages of a bag that break the contract were left out (an incident's recording)."""


#: How far outside the run's measurement stamps another topic's stamp may lie, ns.
ROGUE_STAMP_SLACK_NS = 10_000_000_000


@dataclass
class BagInfo:
    """What :class:`BagSource` found out about a bag.

    Parameters
    ----------
    path : Path
        The bag directory or file given.
    files : list of Path
        The storage files read.
    namespace : str
        The graph namespace the contract topics were found in.
    topics : dict
        ``{contract Topic: topic name in the bag}``.
    custom : dict
        ``custom_data`` of ``metadata.yaml`` (empty without one).
    truncated : bool
        Whether the storage ended before its summary (cut short).
    note : str
        How the end of a truncated file looked.
    """

    path: Path
    files: List[Path]
    namespace: str
    topics: Dict[Topic, str]
    custom: Dict[str, str] = field(default_factory=dict)
    truncated: bool = False
    note: str = ''


# -- locating the storage ----------------------------------------------------------------------
def _locate(path: Path) -> Tuple[Optional[Path], List[Path], str]:
    """Return ``(bag directory with metadata.yaml or None, storage files, storage id)``."""
    if not path.exists():
        raise BagError(f'{str(path)!r}: no such file or directory')
    if path.is_file() and path.name == 'metadata.yaml':
        path = path.parent
    if path.is_dir():
        meta = path / 'metadata.yaml'
        mcaps = sorted(path.glob('*.mcap'))
        db3s = sorted(path.glob('*.db3'))
        if meta.is_file():
            return path, mcaps or db3s, 'mcap' if mcaps or not db3s else 'sqlite3'
        if mcaps:
            return None, mcaps, 'mcap'
        if db3s:
            raise BagError(f'{str(path)!r}: sqlite3 storage without metadata.yaml cannot be '
                           'read; only MCAP bags are recovered without their metadata')
        raise BagError(f'{str(path)!r} is not a rosbag2 bag: the directory has no '
                       'metadata.yaml and no .mcap file')
    with path.open('rb') as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        what = 'is empty' if not head else 'does not start with the MCAP magic'
        raise BagError(f'{str(path)!r} is not a bag: the file {what} (give a bag directory '
                       'or an .mcap file)')
    if (path.parent / 'metadata.yaml').is_file():
        return path.parent, [path], 'mcap'
    return None, [path], 'mcap'


def _load_custom(bag_dir: Optional[Path]) -> Dict[str, str]:
    if bag_dir is None:
        return {}
    import yaml
    try:
        meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text()) or {}
        custom = meta['rosbag2_bagfile_information'].get('custom_data') or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as err:
        raise BagError(f'{str(bag_dir)!r}: metadata.yaml is unreadable ({err})') from None
    return {str(k): str(v) for k, v in custom.items()}


def _match_topics(pairs: Sequence[Tuple[str, str]], namespace: Optional[str],
                  path: Path) -> Tuple[str, Dict[Topic, str]]:
    """Map the bag's ``(topic, type)`` pairs onto the contract, choosing the namespace."""
    found: Dict[str, Dict[Topic, str]] = {}
    absolute: Dict[Topic, str] = {}
    for name, msgtype in pairs:
        for topic in ALL_TOPICS:
            if msgtype != topic.msg_type:
                continue
            if topic.name.startswith('/'):
                if name == topic.name:
                    absolute[topic] = name
            elif name.endswith('/' + topic.name) or name == topic.name:
                ns = name[:-len(topic.name)].rstrip('/') or '/'
                found.setdefault(ns, {})[topic] = name
    if namespace is not None:
        ns = '/' + namespace.strip('/') if namespace.strip('/') else '/'
        if ns not in found:
            raise BagError(f'{str(path)!r}: no contract topic under namespace {ns!r}; '
                           f'namespaces found: {sorted(found) or "none"}')
    elif len(found) == 1:
        ns = next(iter(found))
    elif DEFAULT_NAMESPACE in found:
        ns = DEFAULT_NAMESPACE
    elif found:
        raise BagError(f'{str(path)!r} holds the contract topics of several namespaces '
                       f'{sorted(found)}: choose one with namespace=')
    else:
        listed = ', '.join(f'{n} ({t})' for n, t in pairs) or 'none'
        raise BagError(f'{str(path)!r}: no contract topic in the bag (topics: {listed})')
    topics = dict(found[ns])
    topics.update(absolute)
    return ns, topics


# -- reading messages ---------------------------------------------------------------------------
class BagSource:
    """Raw contract messages of a bag, in the order of the storage (log time for our bags).

    Parameters
    ----------
    path : path-like
        Bag directory, its ``metadata.yaml``, or an ``.mcap`` file.
    namespace : str, optional
        Graph namespace to read when the bag holds several.
    topics : sequence of Topic, optional
        Restrict to these contract topics (default: all found).

    Raises
    ------
    BagError
        If the path is no bag or holds no contract topic.
    """

    def __init__(self, path: Any, namespace: Optional[str] = None,
                 topics: Optional[Sequence[Topic]] = None) -> None:
        self.path = Path(path).expanduser()
        bag_dir, files, storage = _locate(self.path)
        self._bag_dir, self._storage = bag_dir, storage
        custom = _load_custom(bag_dir)
        self._seek_ok = False
        self._conn_pairs: List[Tuple[str, str]] = []
        self._note = ''
        if bag_dir is not None:
            self._seek_ok, self._note = self._probe_anyreader(bag_dir)
        if not self._seek_ok:
            if storage != 'mcap':
                raise BagError(f'{str(self.path)!r}: {self._note}')
            self._conn_pairs = self._scan_channels(files)
        ns, mapping = _match_topics(self._conn_pairs, namespace, self.path)
        if topics is not None:
            mapping = {t: n for t, n in mapping.items() if t in set(topics)}
        self.info = BagInfo(self.path, files, ns, mapping, custom, not self._seek_ok,
                            self._note)

    def _probe_anyreader(self, bag_dir: Path) -> Tuple[bool, str]:
        from rosbags.highlevel import AnyReader
        try:
            with AnyReader([bag_dir]) as reader:
                self._conn_pairs = sorted({(c.topic, c.msgtype) for c in reader.connections})
        except Exception as err:  # noqa: BLE001 - any failure: fall back to streaming
            return False, f'the indexed reader failed ({err})'
        return True, ''

    @staticmethod
    def _scan_channels(files: Sequence[Path]) -> List[Tuple[str, str]]:
        # The lean chunk walk: a chunk is walked record by record only if it may hold
        # channels (its message index does not cover it), so a long bag is scanned fast.
        from hoist_bags.mcap_chunks import McapChunks
        return McapChunks(files).scan_channels()

    def messages(self) -> Iterator[Tuple[Topic, int, bytes]]:
        """Yield ``(contract topic, log time ns, raw CDR)`` of the selected topics.

        For a truncated bag, iteration ends at the last complete chunk and ``self.info.note``
        says where the file was cut.
        """
        by_name = {n: t for t, n in self.info.topics.items()}
        if self._seek_ok:
            from rosbags.highlevel import AnyReader
            n = 0
            try:
                with AnyReader([self._bag_dir]) as reader:
                    conns = [c for c in reader.connections if c.topic in by_name
                             and c.msgtype == by_name[c.topic].msg_type]
                    for conn, stamp, raw in reader.messages(connections=conns):
                        yield by_name[conn.topic], stamp, raw
                        n += 1
            except Exception as err:  # noqa: BLE001 - the reader raises many kinds on corruption
                raise BagError(f'{str(self.path)!r} is unreadable after {n} messages '
                               f'({type(err).__name__}: {err})') from None
            return
        stream = _stream_records(self.info.files)
        for log_time, schema, channel, data in stream:
            topic = by_name.get(channel.topic)
            if topic is not None and schema == topic.msg_type:
                yield topic, log_time, data
        self.info.truncated = bool(stream.note)
        self.info.note = stream.note


class _RecordStream:
    """Iterate ``(log_time, schema name, channel, data)`` of MCAP files without seeking."""

    def __init__(self, files: Sequence[Path], channels_only: bool = False) -> None:
        self.files = files
        self.channels_only = channels_only
        self.note = ''

    def __iter__(self):
        from mcap.exceptions import McapError
        from mcap.records import Channel, Chunk, Footer, Message, Schema
        from mcap.stream_reader import StreamReader, breakup_chunk

        for path in self.files:
            schemas: Dict[int, str] = {}
            channels: Dict[int, Any] = {}
            complete = False
            with path.open('rb') as f:
                reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 30)
                records = reader.records
                while True:
                    try:
                        record = next(records)
                        inner = [record]
                        if isinstance(record, Chunk):
                            if (record.compression == ''
                                    and len(record.data) != record.uncompressed_size):
                                raise EOFError('chunk cut short')
                            inner = breakup_chunk(record, validate_crc=True)
                    except StopIteration:
                        break
                    except (McapError, EOFError, ValueError, struct.error, OSError,
                            RuntimeError, OverflowError, MemoryError, IndexError,
                            KeyError) as err:
                        why = f'{type(err).__name__}: {err}' if str(err) else type(err).__name__
                        self.note = (f'{path.name} ends in an incomplete record at byte '
                                     f'{f.tell()} ({why})')
                        break
                    for rec in inner:
                        if isinstance(rec, Schema):
                            schemas[rec.id] = rec.name
                        elif isinstance(rec, Channel):
                            channels[rec.id] = rec
                            if self.channels_only:
                                yield 0, schemas.get(rec.schema_id, ''), rec, b''
                        elif isinstance(rec, Message) and not self.channels_only:
                            channel = channels.get(rec.channel_id)
                            if channel is not None:
                                yield (rec.log_time, schemas.get(channel.schema_id, ''),
                                       channel, rec.data)
                        elif isinstance(rec, Footer):
                            complete = True
                    if complete:
                        break
            if not complete and not self.note:
                self.note = f'{path.name} ends without its summary and footer'


def _stream_records(files: Sequence[Path], channels_only: bool = False) -> _RecordStream:
    return _RecordStream(files, channels_only)


# -- decoding channel records -------------------------------------------------------------------
def decode_records(topic: Topic, datas: Sequence[bytes], where: str = '',
                   skipped: Optional[List[str]] = None) -> TopicSeries:
    """Decode the raw messages of one channel-record topic into a :class:`TopicSeries`.

    The codec is :func:`hoist_msgs_py.cdr.decode_joint_states`.

    Parameters
    ----------
    topic : Topic
        The contract topic.
    datas : sequence of bytes
        The CDR messages.
    where : str
        Prefix of error messages (the bag).
    skipped : list of str, optional
        If given, a malformed message (not a JointState record, other channels) is left out
        and its reason appended here instead of raising.

    Raises
    ------
    BagError
        If a message is malformed or its channel names differ from the contract (and
        ``skipped`` is None).
    """
    bad: Optional[List[str]] = None if skipped is None else []
    try:
        stamps, values = decode_joint_states(datas, topic.channel_names, bad)
    except CdrError as err:
        raise BagError(f'{where}{topic.name}: {err}') from None
    if bad:
        skipped.extend(f'{where}{topic.name}: {why}' for why in bad)
    return TopicSeries(stamps, values)


# -- the public reader --------------------------------------------------------------------------
def read_run(bag_path: Any, controller: Optional[str] = None, *,
             namespace: Optional[str] = None) -> RunRecord:
    """Read the contract topics of a bag into a :class:`RunRecord`.

    Parameters
    ----------
    bag_path : path-like
        Bag directory (recorder or ``ros2 bag record``), its ``metadata.yaml``, or an
        ``.mcap`` file, complete or cut short.
    controller : str, optional
        Label of the run; default: ``custom_data`` ``hoist.label`` of the bag, else the
        directory (or file) name.
    namespace : str, optional
        Graph namespace to read if the bag holds several (default: the only one, or
        ``/hoist``).

    Returns
    -------
    RunRecord
        One series per channel-record topic found, sorted by stamp. ``meta`` holds ``source``
        (``'bag'``), ``bag``, ``namespace``, ``custom_data``, ``truncated``, ``messages``
        (counts per topic), ``end_stamp_ns``, ``missing_samples`` (gaps in
        ``sample_index`` of ``rig/measurement``) and ``skipped`` (per topic, the messages left
        out because they break the contract).

    Raises
    ------
    BagError
        If the path is no bag, or holds no contract topic.

    Warns
    -----
    BagTruncatedWarning
        For a bag cut short: how many messages were recovered and the stamp it ends at.
    BagSkippedWarning
        For messages left out (not a record, other channels, or a stamp outside the run by
        more than :data:`ROGUE_STAMP_SLACK_NS`): how many per topic and the first reason. The
        recording of an incident (a faulty client's commands) is read, not refused.
    """
    source = BagSource(bag_path, namespace=namespace,
                       topics=[t for t in ALL_TOPICS if t is not DIAGNOSTICS])
    info = source.info
    raw: Dict[Topic, List[bytes]] = {t: [] for t in info.topics}
    for topic, _, data in source.messages():
        raw[topic].append(data)
    where = f'{str(info.path)!r}: '
    series: Dict[str, TopicSeries] = {}
    counts: Dict[str, int] = {}
    skipped: Dict[str, List[str]] = {}
    end_ns = -1
    for topic in RECORD_TOPICS:
        if topic not in raw:
            continue
        skipped[topic.name] = []
        s = decode_records(topic, raw[topic], where, skipped[topic.name])
        if len(s) and np.any(np.diff(s.stamps_ns) < 0):
            order = np.argsort(s.stamps_ns, kind='stable')
            s = TopicSeries(s.stamps_ns[order], s.values[order])
        series[topic.name] = s
        counts[topic.name] = len(s)
        if len(s):
            end_ns = max(end_ns, int(s.stamps_ns.max()))
    if RIG_MEASUREMENT.name in series and len(series[RIG_MEASUREMENT.name]):
        # Stamps no sample of the run can have (a faulty client's sec = -1, hours ahead): left
        # out, so that they neither stretch the time axis nor enter the metrics.
        ys = series[RIG_MEASUREMENT.name].stamps_ns
        lo, hi = int(ys.min()), int(ys.max()) + ROGUE_STAMP_SLACK_NS
        for name, s in list(series.items()):
            rogue = (s.stamps_ns < max(lo, 0) - ROGUE_STAMP_SLACK_NS) | (s.stamps_ns > hi)
            if rogue.any():
                skipped[name].extend(f'{where}{name}: stamp {int(v)} ns outside the run'
                                     for v in s.stamps_ns[rogue])
                series[name] = TopicSeries(s.stamps_ns[~rogue], s.values[~rogue])
                counts[name] = len(series[name])
        end_ns = max(int(s.stamps_ns.max()) for s in series.values() if len(s))
    if CLOCK in raw:
        counts[CLOCK.name] = len(raw[CLOCK])
    n_skipped = {k: len(v) for k, v in skipped.items() if v}
    if n_skipped:
        first = next(v[0] for v in skipped.values() if v)
        warnings.warn(BagSkippedWarning(
            f'{str(info.path)!r}: left out {sum(n_skipped.values())} message(s) that break the '
            f'contract ({", ".join(f"{k} {v}" for k, v in n_skipped.items())}); first: '
            f'{first}'), stacklevel=2)
    missing = 0
    if RIG_MEASUREMENT.name in series and len(series[RIG_MEASUREMENT.name]):
        k = series[RIG_MEASUREMENT.name].values[:, Y_K]
        missing = int(k.max() - k.min() + 1 - np.unique(k).size)
    label = controller or next((info.custom[k] for k in LABEL_KEYS if info.custom.get(k)),
                               None) or _default_label(info.path)
    if info.truncated:
        total = sum(counts.values())
        end = f'{end_ns * 1e-9:.3f} s (stamp {end_ns} ns)' if end_ns >= 0 else 'its start'
        warnings.warn(BagTruncatedWarning(
            f'{str(info.path)!r} was cut short: recovered {total} messages of the contract '
            f'topics ({", ".join(f"{k} {v}" for k, v in counts.items())}); the bag ends at '
            f'{end}. {info.note}'), stacklevel=2)
    meta = {'source': 'bag', 'bag': str(info.path), 'namespace': info.namespace,
            'custom_data': dict(info.custom), 'truncated': info.truncated,
            'messages': counts, 'end_stamp_ns': end_ns, 'missing_samples': missing,
            'skipped': n_skipped}
    return RunRecord(label, series, SAMPLE_PERIOD_S, meta)


def _default_label(path: Path) -> str:
    if path.is_file():
        return path.parent.name if path.name == 'metadata.yaml' else path.stem
    return path.name
