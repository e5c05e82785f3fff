"""ROS-free reading and writing of ROS 2 bags in MCAP, the way rosbag2's MCAP storage does it.

No rclpy here: the recorder and replay nodes are thin shells around this module, and the offline
re-evaluation and the tests use it without ROS.

What a file written by :class:`BagWriter` contains (docs/bags.md has the why):

- header profile ``ros2``; one schema per type, encoding ``ros2msg``, named ``pkg/msg/Type``, text
  = the installed ``.msg`` with its dependencies expanded (80 ``=`` then ``MSG: pkg/msg/Type``);
- one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (rosbag2 v9
  YAML) and ``topic_type_hash`` (RIHS01 from the installed type description);
- messages with ``log_time`` = receive time and ``publish_time`` = header stamp when the type
  starts with a ``std_msgs/Header`` (else receive time), data = the CDR bytes exactly as received;
- zstd-compressed chunks, closed by size or age (the bound on loss if the process is killed);
- on close: a ``rosbag2`` metadata record (``serialized_metadata``), the summary and indexes; in
  directory layout also a ``metadata.yaml`` beside the ``<name>_<i>.mcap`` files.

:class:`BagReader` reads these, rosbag2's and other writers' bags (a bag directory or one
``.mcap`` file); a file without summary (writer killed) is read as a stream up to its last
complete record. Every problem is a :class:`BagError` whose message says what and where.
"""

import dataclasses
import glob
import os
import re
import struct
import sys
import time
import zlib

from belt_core import cdr
import yaml

ROS_DISTRO = 'jazzy'
BAG_VERSION = 9  # rosbag2 metadata version of Jazzy (QoS enums as strings)
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
PROFILE = 'ros2'
LIBRARY = 'belt_bag (mcap python)'
SEPARATOR = '=' * 80

PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring',
})

# rmw "infinite" duration as rosbag2 writes it (RMW_DURATION_INFINITE = INT64_MAX ns).
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_QOS_DEFAULTS = {
    'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': _INFINITE, 'lifespan': _INFINITE, 'liveliness': 'automatic',
    'liveliness_lease_duration': _INFINITE, 'avoid_ros_namespace_conventions': False,
}
# rosbag2 v8 and earlier wrote the rmw enum values as integers.
_QOS_ENUMS = {
    'history': {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'},
    'reliability': {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                    4: 'best_available'},
    'durability': {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
                   4: 'best_available'},
    'liveliness': {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
                   5: 'best_available'},
}


class _Dumper(yaml.SafeDumper):
    """Plain YAML, no anchors/aliases (rosbag2's yaml-cpp reader expects none)."""

    def ignore_aliases(self, data):
        return True


def _dump(data):
    return yaml.dump(data, Dumper=_Dumper, default_flow_style=False, sort_keys=False)


class BagError(Exception):
    """A bag that cannot be read or written; the message names the file and the place."""


# --------------------------------------------------------------------------- message definitions

def ament_prefixes():
    """Install prefixes to search for message definitions: AMENT_PREFIX_PATH, then sys.prefix."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    return prefixes


def normalize_type(msgtype):
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'."""
    parts = msgtype.strip('/').split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    if len(parts) == 3:
        return '/'.join(parts)
    raise BagError(f'not a ROS 2 type name: {msgtype!r} (expected pkg/msg/Type)')


def _field_types(text, package):
    """Non-primitive field types of a .msg text, as pkg/msg/Type, in order of appearance."""
    deps = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or '=' in parts[1] or (len(parts) > 2 and parts[2].startswith('=')):
            continue  # constant (TYPE NAME=VALUE)
        ftype = re.sub(r'\[.*\]$', '', parts[0])
        ftype = re.sub(r'<=\d+$', '', ftype)
        if ftype in PRIMITIVES:
            continue
        if ftype == 'Header':
            ftype = 'std_msgs/Header'
        if '/' not in ftype:
            ftype = f'{package}/{ftype}'
        deps.append(normalize_type(ftype))
    return deps


class MsgDefs:
    """Message definitions from installed ``share/<pkg>/msg/<Type>.msg`` files (cached)."""

    def __init__(self, prefixes=None):
        self.prefixes = list(prefixes) if prefixes is not None else ament_prefixes()
        self._text = {}
        self._full = {}

    def _find(self, msgtype, ext):
        pkg, sub, name = normalize_type(msgtype).split('/')
        for prefix in self.prefixes:
            path = os.path.join(prefix, 'share', pkg, sub, f'{name}.{ext}')
            if os.path.isfile(path):
                return path
        return None

    def text(self, msgtype):
        """The .msg text of one type; BagError naming the prefixes searched if not installed."""
        msgtype = normalize_type(msgtype)
        if msgtype not in self._text:
            path = self._find(msgtype, 'msg')
            if path is None:
                raise BagError(f'no message definition for {msgtype} in '
                               f'{os.pathsep.join(self.prefixes)} (share/<pkg>/msg/*.msg)')
            with open(path, encoding='utf-8') as f:
                self._text[msgtype] = f.read()
        return self._text[msgtype]

    def full_text(self, msgtype):
        """rosbag2's ros2msg schema: the type's text, then each dependency once (depth first)."""
        msgtype = normalize_type(msgtype)
        if msgtype in self._full:
            return self._full[msgtype]
        parts = [self.text(msgtype)]
        seen = {msgtype}
        stack = list(reversed(_field_types(parts[0], msgtype.split('/')[0])))
        while stack:
            dep = stack.pop()
            if dep in seen:
                continue
            seen.add(dep)
            text = self.text(dep)
            parts.append(f'{SEPARATOR}\nMSG: {dep}\n{text}')
            stack.extend(reversed(_field_types(text, dep.split('/')[0])))
        full = '\n'.join(p if p.endswith('\n') else p + '\n' for p in parts)
        self._full[msgtype] = full
        return full

    def header_first(self, msgtype):
        """True when the first field is a std_msgs/Header (its stamp is at CDR offset 4)."""
        first = _first_field(self.text(msgtype), normalize_type(msgtype).split('/')[0])
        return first == 'std_msgs/msg/Header'

    def type_hash(self, msgtype):
        """RIHS01 hash from the installed type description (.json), or '' if there is none."""
        path = self._find(msgtype, 'json')
        if path is None:
            return ''
        import json
        try:
            with open(path, encoding='utf-8') as f:
                hashes = json.load(f).get('type_hashes', [])
        except (OSError, ValueError):
            return ''
        want = normalize_type(msgtype)
        return next((h['hash_string'] for h in hashes if h.get('type_name') == want), '')


def _first_field(text, package):
    """Type of the first field of a .msg text (None if it has no complex first field)."""
    for line in text.splitlines():
        code = line.split('#', 1)[0].strip()
        parts = code.split()
        if len(parts) < 2 or '=' in parts[1] or (len(parts) > 2 and parts[2].startswith('=')):
            continue  # blank, comment or constant
        deps = _field_types(code, package)
        return deps[0] if deps else None
    return None


def header_stamp_ns(data):
    """Stamp (ns) of a CDR message whose first field is a std_msgs/Header; None if unusable
    (not plain CDR, too short, out of range, or zero: a stamp nobody set)."""
    try:
        sec, nsec = cdr.header_stamp(data)
    except cdr.CdrError:
        return None
    if sec < 0 or nsec >= 1_000_000_000 or (sec == 0 and nsec == 0):
        return None
    return sec * 1_000_000_000 + nsec


# --------------------------------------------------------------------------- QoS

def qos_profile(history='unknown', depth=0, reliability='reliable', durability='volatile',
                **others):
    """A QoS profile dict in rosbag2 v9 form (policy names lowercase, durations sec/nsec)."""
    prof = dict(_QOS_DEFAULTS)
    prof.update(history=history, depth=int(depth), reliability=reliability,
                durability=durability)
    prof.update(others)
    return prof


def qos_profiles_to_yaml(profiles):
    """The channel metadata ``offered_qos_profiles`` string (rosbag2 v9 block YAML)."""
    if not profiles:
        return ''
    out = [qos_profile(**p) for p in profiles]
    return _dump(out).strip()


def qos_profiles_from_yaml(text):
    """Parse ``offered_qos_profiles`` of any rosbag2 version into v9-form dicts."""
    if not text:
        return []
    try:
        items = yaml.safe_load(text) or []
    except yaml.YAMLError as exc:
        raise BagError(f'offered_qos_profiles is not YAML: {exc}') from None
    out = []
    for item in items if isinstance(items, list) else []:
        if not isinstance(item, dict):
            continue
        prof = dict(_QOS_DEFAULTS)
        for key, value in item.items():
            if key in _QOS_ENUMS and isinstance(value, int):
                value = _QOS_ENUMS[key].get(value, 'unknown')
            elif key in _QOS_ENUMS and isinstance(value, str):
                value = value.lower()
            prof[key] = value
        out.append(prof)
    return out


# --------------------------------------------------------------------------- writing

class _DirectFile:
    """Unbuffered file for the mcap writer: each completed chunk reaches the OS at once.

    (A raw FileIO would be wrapped in a BufferedWriter by mcap; this object is not a RawIOBase.)
    ``writes`` counts write calls so the writer can tell that a chunk was just finalized.
    """

    def __init__(self, path):
        self._f = open(path, 'xb', buffering=0)
        self.writes = 0
        self.size = 0

    def write(self, data):
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            view = view[n:]
        self.writes += 1
        self.size += len(data)
        return len(data)

    def tell(self):
        return self.size

    def flush(self):
        pass

    def close(self):
        self._f.close()


@dataclasses.dataclass
class _Topic:
    name: str
    msgtype: str
    qos: list
    header_first: bool
    type_hash: str
    count: int = 0  # messages in the whole bag
    durable: int = 0  # of those, messages in chunks already written to the file


class BagWriter:
    """rosbag2-compatible MCAP writer (see the module docstring for what is written).

    ``path`` ending in ``.mcap``: one file (no splitting). Otherwise a rosbag2 bag directory
    (created; must not exist or be empty) holding ``<name>_0.mcap``, ``<name>_1.mcap``, ... and,
    after close, ``metadata.yaml``. A chunk is written when it exceeds ``chunk_size`` bytes or
    its first message is ``chunk_duration`` s old (checked on each write and on :meth:`tick`);
    that bounds what a SIGKILL can lose. ``split_size`` (bytes) / ``split_duration`` (s) > 0
    start a new file. ``compression``: 'zstd', 'lz4' or 'none'.
    """

    def __init__(self, path, chunk_size=1 << 20, chunk_duration=1.0, compression='zstd',
                 split_size=0, split_duration=0.0, msgdefs=None):
        from mcap.writer import CompressionType
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 'none': CompressionType.NONE, '': CompressionType.NONE}
        if compression not in kinds:
            raise BagError(f'compression {compression!r}: use zstd, lz4 or none')
        if chunk_size <= 0 or chunk_duration <= 0:
            raise BagError('chunk_size and chunk_duration must be > 0')
        self._compression = kinds[compression]
        self._compression_name = compression if compression != 'none' else ''
        self.chunk_size = int(chunk_size)
        self.chunk_duration = float(chunk_duration)
        self.split_size = int(split_size)
        self.split_duration = float(split_duration)
        self.msgdefs = msgdefs or MsgDefs()
        path = os.path.abspath(os.path.expanduser(str(path)))
        self.single_file = path.endswith('.mcap')
        if self.single_file and (self.split_size or self.split_duration):
            raise BagError(f'{path}: splitting needs a bag directory, not a .mcap file path')
        try:
            if self.single_file:
                os.makedirs(os.path.dirname(path), exist_ok=True)
                if os.path.exists(path):
                    raise BagError(f'{path}: exists already, not overwriting')
            else:
                if os.path.exists(path) and (not os.path.isdir(path) or os.listdir(path)):
                    raise BagError(f'{path}: exists already and is not an empty directory')
                os.makedirs(path, exist_ok=True)
        except OSError as exc:
            raise BagError(f'cannot create bag at {path}: {exc.strerror}') from None
        self.path = path
        self.topics = {}
        self.files = []  # per file: dict(path, start, end, count)
        self._file = None
        self._writer = None
        self._channels = {}  # topic -> channel id in the current file
        self._schemas = {}  # msgtype -> schema id in the current file
        self._chunk_t0 = None  # monotonic time of the first message of the open chunk
        self._open_counts = {}  # topic -> messages in the open (unwritten) chunk
        self._writes_seen = 0
        self._file_t0 = None
        self.closed = False
        self._open_file()

    # -- files
    def _file_path(self, index):
        if self.single_file:
            return self.path
        return os.path.join(self.path, f'{os.path.basename(self.path)}_{index}.mcap')

    def _open_file(self):
        from mcap.writer import Writer
        path = self._file_path(len(self.files))
        try:
            self._file = _DirectFile(path)
        except OSError as exc:
            raise BagError(f'cannot create {path}: {exc.strerror}') from None
        self._writer = Writer(self._file, chunk_size=self.chunk_size,
                              compression=self._compression)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self.files.append({'path': path, 'start': None, 'end': None, 'count': 0, 'counts': {}})
        self._channels = {}
        self._schemas = {}
        self._chunk_t0 = None
        self._writes_seen = self._file.writes
        self._file_t0 = time.monotonic()
        for topic in self.topics.values():
            self._register(topic)

    def _close_file(self):
        info = self.files[-1]
        meta = _dump(self._metadata([info]))
        self._writer.add_metadata('rosbag2', {'serialized_metadata': meta})
        self._writer.finish()
        self._file.close()

    def _register(self, topic):
        if topic.msgtype not in self._schemas:
            try:
                data = self.msgdefs.full_text(topic.msgtype).encode()
                encoding = SCHEMA_ENCODING
            except BagError:
                data, encoding = b'', ''  # rosbag2 also writes an empty schema then
            self._schemas[topic.msgtype] = self._writer.register_schema(
                topic.msgtype, encoding, data)
        meta = {'offered_qos_profiles': qos_profiles_to_yaml(topic.qos)}
        if topic.type_hash:
            meta['topic_type_hash'] = topic.type_hash
        self._channels[topic.name] = self._writer.register_channel(
            topic.name, MESSAGE_ENCODING, self._schemas[topic.msgtype], meta)

    # -- public
    def add_topic(self, name, msgtype, qos_profiles=()):
        """Declare a topic (once); its schema comes from the installed .msg files."""
        msgtype = normalize_type(msgtype)
        if name in self.topics:
            if self.topics[name].msgtype != msgtype:
                raise BagError(f'topic {name} already has type {self.topics[name].msgtype}')
            return
        try:
            header_first = self.msgdefs.header_first(msgtype)
        except BagError:
            header_first = False
        topic = _Topic(name, msgtype, [qos_profile(**q) for q in qos_profiles], header_first,
                       self.msgdefs.type_hash(msgtype))
        self.topics[name] = topic
        self._register(topic)

    def write(self, topic, data, log_time, publish_time=None):
        """Append one serialized (CDR) message; log_time/publish_time in ns."""
        info = self.topics[topic]
        if publish_time is None:
            publish_time = (header_stamp_ns(data) if info.header_first else None) or log_time
        self._maybe_split()
        now = time.monotonic()
        if self._chunk_t0 is None:
            self._chunk_t0 = now
        self._writer.add_message(self._channels[topic], log_time, bytes(data), publish_time)
        info.count += 1
        self._open_counts[topic] = self._open_counts.get(topic, 0) + 1
        f = self.files[-1]
        f['count'] += 1
        f['counts'][topic] = f['counts'].get(topic, 0) + 1
        f['start'] = log_time if f['start'] is None else min(f['start'], log_time)
        f['end'] = log_time if f['end'] is None else max(f['end'], log_time)
        if self._file.writes != self._writes_seen:  # mcap finalized a chunk (size reached)
            self._writes_seen = self._file.writes
            self._chunk_t0 = None
            self._commit()
        else:
            self.tick(now)

    def _commit(self):
        """The open chunk reached the file: its messages are durable now."""
        for topic, n in self._open_counts.items():
            self.topics[topic].durable += n
        self._open_counts = {}

    def tick(self, now=None):
        """Write the open chunk if it is older than chunk_duration (call when idle too)."""
        now = time.monotonic() if now is None else now
        if self._chunk_t0 is not None and now - self._chunk_t0 >= self.chunk_duration:
            self._writer.flush()
            self._writes_seen = self._file.writes
            self._chunk_t0 = None
            self._commit()

    def _maybe_split(self):
        if self.single_file or not self.files[-1]['count']:
            return
        if ((self.split_size and self._file.size >= self.split_size)
                or (self.split_duration
                    and time.monotonic() - self._file_t0 >= self.split_duration)):
            self._close_file()
            self._open_file()

    @property
    def bytes_written(self):
        """Bytes in all files so far (the open chunk not included)."""
        return sum(os.path.getsize(f['path']) for f in self.files[:-1]) + self._file.size

    def close(self):
        """Finish the file (summary, indexes, rosbag2 record) and write metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        self._close_file()
        self._commit()
        if not self.single_file:
            meta = {'rosbag2_bagfile_information': self._metadata(self.files)}
            tmp = os.path.join(self.path, 'metadata.yaml.tmp')
            with open(tmp, 'w', encoding='utf-8') as f:
                f.write(_dump(meta))
            os.replace(tmp, os.path.join(self.path, 'metadata.yaml'))

    def _metadata(self, files):
        starts = [f['start'] for f in files if f['start'] is not None]
        ends = [f['end'] for f in files if f['end'] is not None]
        start = min(starts) if starts else 0
        end = max(ends) if ends else 0
        counts = {}
        for f in files:
            for topic, n in f['counts'].items():
                counts[topic] = counts.get(topic, 0) + n
        names = [os.path.basename(f['path']) for f in files]
        return {
            'version': BAG_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': end - start},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(f['count'] for f in files),
            'topics_with_message_count': [{
                'topic_metadata': {
                    'name': t.name, 'type': t.msgtype, 'serialization_format': MESSAGE_ENCODING,
                    'offered_qos_profiles': [qos_profile(**q) for q in t.qos],
                    'type_description_hash': t.type_hash,
                },
                'message_count': counts.get(t.name, 0),
            } for t in self.topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': names,
            'files': [{
                'path': os.path.basename(f['path']),
                'starting_time': {'nanoseconds_since_epoch': f['start'] or 0},
                'duration': {'nanoseconds': (f['end'] or 0) - (f['start'] or 0)},
                'message_count': f['count'],
            } for f in files],
            'custom_data': {'chunk_compression': self._compression_name or 'none'},
            'ros_distro': ROS_DISTRO,
        }

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# --------------------------------------------------------------------------- reading

@dataclasses.dataclass
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    count: int
    qos: list  # offered QoS profiles (v9-form dicts)
    schema_encoding: str = SCHEMA_ENCODING


@dataclasses.dataclass
class BagMessage:
    """One message: ``data`` is the CDR exactly as stored; ``decoded`` only with decode=True."""

    topic: str
    msgtype: str
    log_time: int  # ns
    publish_time: int  # ns
    data: bytes
    decoded: object = None


def _bag_files(path):
    """The .mcap files of a bag directory (metadata.yaml order, else by index) or one file."""
    if not os.path.exists(path):
        raise BagError(f'{path}: no such file or directory')
    if not os.path.isdir(path):
        return [path]
    meta = os.path.join(path, 'metadata.yaml')
    if os.path.isfile(meta):
        try:
            with open(meta, encoding='utf-8') as f:
                info = yaml.safe_load(f)['rosbag2_bagfile_information']
            names = info['relative_file_paths']
            storage = info.get('storage_identifier', 'mcap')
        except (OSError, KeyError, TypeError, yaml.YAMLError) as exc:
            raise BagError(f'{meta}: not a rosbag2 metadata file ({exc})') from None
        if storage != 'mcap':
            raise BagError(f'{path}: storage {storage!r}, only mcap bags are supported')
        if info.get('compression_mode'):
            raise BagError(f'{path}: rosbag2 {info["compression_mode"]} compression '
                           'is not supported (MCAP chunk compression is)')
        files = [os.path.join(path, os.path.basename(n)) for n in names]
        missing = [f for f in files if not os.path.exists(f)]
        if missing:
            raise BagError(f'{path}: files listed in metadata.yaml are missing: '
                           + ', '.join(missing))
        return files

    def index(name):
        m = re.search(r'_(\d+)\.mcap$', name)
        return (int(m.group(1)) if m else -1, name)
    files = sorted(glob.glob(os.path.join(path, '*.mcap')), key=index)
    if not files:
        raise BagError(f'{path}: directory holds no .mcap file')
    return files


class _McapFile:
    """One MCAP file: summary when present, else a stream scan to the last complete record."""

    def __init__(self, path):
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader
        self.path = path
        try:
            self._f = open(path, 'rb')
        except OSError as exc:
            raise BagError(f'{path}: cannot open ({exc.strerror})') from None
        self.size = os.fstat(self._f.fileno()).st_size
        head = self._f.read(8)
        if head != b'\x89MCAP0\r\n':
            self._f.close()
            what = 'empty file' if not head else 'not an MCAP file (bad magic)'
            raise BagError(f'{path}: {what}')
        self.summary = None
        self.profile = ''
        try:
            self._f.seek(0)
            reader = SeekingReader(self._f)
            self.profile = reader.get_header().profile
            self.summary = reader.get_summary()
        except (McapError, struct.error, ValueError, EOFError, StopIteration):
            self.summary = None  # no footer: writer killed, or truncated
        self.problem = None  # set when a stream read stops early: 'what at byte N'
        self.channels = {}
        self.schemas = {}
        if self.summary is not None:
            self.channels = dict(self.summary.channels)
            self.schemas = dict(self.summary.schemas)

    def close(self):
        self._f.close()

    def counts(self):
        """{channel id: count} from the statistics, or None if not present."""
        if self.summary is not None and self.summary.statistics is not None:
            return dict(self.summary.statistics.channel_message_counts)
        return None

    def messages(self, channel_ids=None):
        """(channel, message) in log-time order (summary) or file order (stream)."""
        if self.summary is not None and self.summary.chunk_indexes:
            yield from self._indexed(channel_ids)
        else:
            yield from self._stream(channel_ids)

    def metadata_records(self):
        """The file's metadata records (mcap's MetadataRecord), from its summary's index."""
        from mcap.reader import SeekingReader
        self._f.seek(0)
        return list(SeekingReader(self._f).iter_metadata())

    def _indexed(self, channel_ids):
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader
        self._f.seek(0)
        reader = SeekingReader(self._f, validate_crcs=True)
        topics = None
        if channel_ids is not None:
            topics = sorted({self.channels[c].topic for c in channel_ids})
        try:
            for _, channel, msg in reader.iter_messages(topics=topics, log_time_order=True):
                yield channel, msg
        except (McapError, struct.error, ValueError, EOFError, zlib.error) as exc:
            raise BagError(f'{self.path}: corrupt chunk ({exc})') from None
        except Exception as exc:  # zstd/lz4 raise their own error types
            raise BagError(f'{self.path}: corrupt chunk ({type(exc).__name__}: {exc})') from None

    def _stream(self, channel_ids):
        from mcap.records import Channel, Chunk, Footer, Message, Schema
        from mcap.stream_reader import breakup_chunk, StreamReader
        self._f.seek(0)
        reader = StreamReader(self._f, skip_magic=False, emit_chunks=True)
        good = 8
        records = reader.records
        while True:
            try:
                record = next(records)
                if isinstance(record, Chunk):
                    inner = list(breakup_chunk(record, validate_crc=True))
                else:
                    inner = [record]
            except StopIteration:
                return
            except Exception as exc:  # any parse/decompress/CRC error ends the readable part
                tail = self.size - good
                if tail == 0:
                    what = (f'ends at byte {good} without summary and footer (writer killed?); '
                            'read up to there')
                elif tail < 9 or self._record_runs_past_end(good):
                    what = (f'truncated at byte {good} of {self.size} (last complete record; '
                            f'{tail} bytes after it unreadable, no summary: writer killed?)')
                else:
                    what = f'corrupt record at byte {good} ({type(exc).__name__}: {exc})'
                self.problem = what
                return
            good = self._f.tell()
            for rec in inner:
                if isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    self.channels[rec.id] = rec
                elif isinstance(rec, Message):
                    if channel_ids is None or rec.channel_id in channel_ids:
                        yield self.channels[rec.channel_id], rec
                elif isinstance(rec, Footer):
                    return

    def _record_runs_past_end(self, offset):
        pos = self._f.tell()
        try:
            self._f.seek(offset)
            head = self._f.read(9)
            if len(head) < 9:
                return True
            return offset + 9 + struct.unpack_from('<Q', head, 1)[0] > self.size
        finally:
            self._f.seek(pos)

    def scan_channels(self):
        """Channels and per-channel counts by reading the file (no summary)."""
        counts = {}
        for channel, _ in self._stream(None):
            counts[channel.id] = counts.get(channel.id, 0) + 1
        for cid in self.channels:
            counts.setdefault(cid, 0)
        return counts


class BagReader:
    """Read a bag directory or one .mcap file; errors are :class:`BagError`.

    ``topics``: {name: TopicInfo}. ``messages(topics=None, decode=False)`` yields
    :class:`BagMessage` file after file; ``problems`` lists what stopped a file early
    (truncated or corrupt tail), filled as the files are read. Use as a context manager.
    """

    def __init__(self, path):
        self.path = os.path.abspath(os.path.expanduser(str(path)))
        self.problems = []
        self._files = []
        try:
            for f in _bag_files(self.path):
                self._files.append(_McapFile(f))
            self.topics = self._read_topics()
        except BaseException:
            self.close()
            raise

    @property
    def files(self):
        """Paths of the bag's .mcap files in reading order."""
        return [f.path for f in self._files]

    @property
    def complete(self):
        """True if every file has its summary (closed cleanly)."""
        return all(f.summary is not None for f in self._files)

    def _read_topics(self):
        topics = {}
        for f in self._files:
            counts = f.counts()
            if counts is None:
                counts = f.scan_channels()
                if f.problem:
                    self.problems.append(f'{f.path}: {f.problem}')
                    f.problem = None
            for cid, channel in f.channels.items():
                schema = f.schemas.get(channel.schema_id)
                msgtype = schema.name if schema is not None else ''
                if channel.message_encoding != MESSAGE_ENCODING:
                    raise BagError(f'{f.path}: topic {channel.topic} has message encoding '
                                   f'{channel.message_encoding!r}, not cdr (not a ROS 2 bag)')
                info = topics.get(channel.topic)
                if info is None:
                    qos = qos_profiles_from_yaml(channel.metadata.get('offered_qos_profiles', ''))
                    info = topics[channel.topic] = TopicInfo(
                        channel.topic, msgtype, 0, qos,
                        schema.encoding if schema is not None else '')
                info.count += counts.get(cid, 0)
        return topics

    @property
    def message_count(self):
        return sum(t.count for t in self.topics.values())

    def messages(self, topics=None, decode=False):
        """Messages of the given topics (all if None), in log-time order within each file."""
        decoders = {}
        factory = None
        if decode:
            from mcap_ros2.decoder import DecoderFactory
            factory = DecoderFactory()
        self.problems = []
        for f in self._files:
            ids = None
            if topics is not None:
                ids = {c for c, ch in f.channels.items() if ch.topic in topics}
                if f.summary is not None and not ids:
                    continue
            for channel, msg in f.messages(ids if f.summary is not None else None):
                if topics is not None and channel.topic not in topics:
                    continue
                schema = f.schemas.get(channel.schema_id)
                decoded = None
                if decode:
                    key = (f.path, channel.schema_id)
                    if key not in decoders:
                        try:
                            decoders[key] = factory.decoder_for(channel.message_encoding, schema)
                        except Exception as exc:
                            raise BagError(f'{f.path}: cannot decode schema '
                                           f'{schema.name if schema else "?"}: {exc}') from None
                    if decoders[key] is None:
                        raise BagError(f'{f.path}: no ROS 2 decoder for topic {channel.topic}')
                    try:
                        decoded = decoders[key](msg.data)
                    except Exception as exc:
                        raise BagError(f'{f.path}: message on {channel.topic} at log time '
                                       f'{msg.log_time} does not decode: {exc}') from None
                yield BagMessage(channel.topic, schema.name if schema else '', msg.log_time,
                                 msg.publish_time, bytes(msg.data), decoded)
            if f.problem:
                self.problems.append(f'{f.path}: {f.problem}')
                f.problem = None

    def metadata(self):
        """The rosbag2 metadata records' serialized_metadata, parsed (one per file)."""
        out = []
        for f in self._files:
            if f.summary is None:
                continue
            for rec in f.metadata_records():
                if rec.name == 'rosbag2':
                    out.append(yaml.safe_load(rec.metadata.get('serialized_metadata', '')))
        return out

    def close(self):
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def describe(path):
    """A few lines about a bag (files, completeness, topics with counts), for CLIs and tests."""
    with BagReader(path) as bag:
        lines = [f'bag {bag.path}: {len(bag.files)} file(s), {bag.message_count} messages'
                 + ('' if bag.complete else ' (incomplete: no summary)')]
        for t in sorted(bag.topics.values(), key=lambda t: t.name):
            lines.append(f'  {t.name}  {t.msgtype}  {t.count}')
        lines += [f'  problem: {p}' for p in bag.problems]
    return '\n'.join(lines)


__all__ = ['BagError', 'BagMessage', 'BagReader', 'BagWriter', 'MsgDefs', 'TopicInfo',
           'describe', 'header_stamp_ns', 'normalize_type', 'qos_profile',
           'qos_profiles_from_yaml', 'qos_profiles_to_yaml']
