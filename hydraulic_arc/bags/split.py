"""A recording split into several MCAP files, laid out and described as rosbag2 (Jazzy) does.

A split recording is a folder ``NAME/`` holding ``NAME_0.mcap``, ``NAME_1.mcap``, … and, once
closed, one ``metadata.yaml`` (``rosbag2_bagfile_information``, version 9) that lists every
file with its start, duration and message count, and every topic with its total count:
what ``ros2 bag info`` and ``ros2 bag play`` read, and what
:func:`hydraulic_arc.bags.rosbag_mcap.bag_files` follows to read the folder as one run.

When to split is rosbag2's rule (``rosbag2_cpp`` ``SequentialWriter::should_split_bagfile``),
checked before each message is written, so the message that triggers a split is the first of
the new file and no message is lost or written twice:

* by size: the current file holds ``max_bag_size`` bytes or more. The file grows a whole
  chunk at a time (the data sink of ``rosbag2_storage_mcap`` does too), so a file ends at a
  chunk boundary and may exceed the size by up to one chunk;
* by duration: the message's log time is more than ``max_bag_duration_s`` after the log time
  of the current file's first message;
* on request: :meth:`SplitBagWriter.split` (the recorder's ``~/split_bagfile``).

rosbag2 refuses a size below its storage plugin's minimum (``get_minimum_split_file_size``:
1024 bytes for MCAP, 86016 for sqlite3); so does :class:`SplitBagWriter`
(:data:`MIN_SPLIT_SIZE`). As rosbag2, it writes ``metadata.yaml`` on close: a folder whose
writer was killed has none, and :func:`~hydraulic_arc.bags.rosbag_mcap.bag_files` then
reads its ``NAME_<i>.mcap`` files in index order (``ros2 bag reindex`` rebuilds the file).
Each file's ``rosbag2`` record holds the metadata of the whole recording up to that file,
and each file starts with the latest Metadata records given to :meth:`add_metadata`
(the ``hydraulic_arc`` provenance), so one file alone still opens with its context.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any, Dict, List, Optional, Tuple

from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.core.errors import BagError

#: rosbag2_storage_mcap's ``MCAPStorage::get_minimum_split_file_size`` (bytes).
MIN_SPLIT_SIZE = 1024


def check_split_options(max_bag_size: int, max_bag_duration_s: float) -> None:
    """
    Refuse split options rosbag2 refuses, with its reason.

    :param max_bag_size: bytes per file; 0: no split by size.
    :param max_bag_duration_s: seconds per file; 0: no split by duration.
    :raises BagError: if either is negative or the size is below :data:`MIN_SPLIT_SIZE`.
    """
    if max_bag_size < 0 or max_bag_duration_s < 0:
        raise BagError(f'max_bag_size ({max_bag_size}) and max_bag_duration '
                       f'({max_bag_duration_s}) must not be negative (0: no split)')
    if 0 < max_bag_size < MIN_SPLIT_SIZE:
        raise BagError(f'max_bag_size {max_bag_size} is below the minimum split size of the '
                       f'MCAP storage, {MIN_SPLIT_SIZE} bytes (0: no split by size)')


class SplitBagWriter:
    """
    Write a rosbag2 bag folder, splitting it into files as rosbag2 does; a context manager.

    The same writing interface as :class:`~hydraulic_arc.bags.rosbag_mcap.BagWriter`
    (:meth:`write_raw`, :meth:`flush`, :meth:`add_metadata`, :meth:`close`, ``counts``).

    :param path: the folder to create (it must not exist); its name is the files' stem.
    :param max_bag_size: split when the current file holds this many bytes; 0: never.
    :param max_bag_duration_s: split when a message comes more than this many seconds after
        the current file's first; 0: never.
    :param chunk_size: MCAP chunk size (uncompressed bytes).
    :param compression: ``zstd``, ``lz4`` or ``none``.
    :param namespace: namespace that relative topic names resolve in.
    :raises BagError: on options rosbag2 refuses, or if the folder cannot be created.
    """

    def __init__(self, path: 'os.PathLike[str] | str', max_bag_size: int = 0,
                 max_bag_duration_s: float = 0.0, chunk_size: int = rb.DEFAULT_CHUNK_SIZE,
                 compression: str = 'zstd', namespace: str = '/') -> None:
        check_split_options(int(max_bag_size), float(max_bag_duration_s))
        self.path = pathlib.Path(path)
        if self.path.exists():
            raise BagError(f'cannot create bag folder {self.path}: it already exists')
        try:
            self.path.mkdir(parents=False)
        except OSError as err:
            raise BagError(f'cannot create bag folder {self.path}: '
                           f'{err.strerror or err}') from None
        self.namespace = namespace
        self.max_bag_size = int(max_bag_size)
        self._max_duration_ns = int(round(float(max_bag_duration_s) * 1e9))
        self._chunk_size = int(chunk_size)
        self._compression = compression
        #: the latest data of each Metadata record name, written at the start of every file
        self._records: Dict[str, Dict[str, Any]] = {}
        #: (topic, type) -> (QoS YAML, type hash) first given: every file's channel gets it
        self._channel_info: Dict[Tuple[str, str], Tuple[Optional[str], Optional[str]]] = {}
        #: the metadata() of each closed file
        self._closed_files: List[Dict[str, Any]] = []
        self._file_start_ns: Optional[int] = None
        self._closed = False
        self._current = self._open(0)

    def __enter__(self) -> 'SplitBagWriter':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _open(self, index: int) -> rb.BagWriter:
        writer = rb.BagWriter(self.path / f'{self.path.name}_{index}.mcap',
                              chunk_size=self._chunk_size, compression=self._compression,
                              namespace=self.namespace)
        self._file_start_ns = None
        for name, data in self._records.items():
            writer.add_metadata(name, data)
        return writer

    @property
    def file_path(self) -> pathlib.Path:
        """Return the file being written."""
        return self._current.file_path

    @property
    def files(self) -> List[pathlib.Path]:
        """Return every file of the recording so far, the current one last."""
        return [self.path / f['files'][0]['path'] for f in self._closed_files] + [self.file_path]

    @property
    def counts(self) -> Dict[str, int]:
        """Return the messages written so far per resolved topic, all files together."""
        total: Dict[str, int] = {}
        for info in self._closed_files + [self._current.metadata()]:
            for topic in info['topics_with_message_count']:
                name = topic['topic_metadata']['name']
                total[name] = total.get(name, 0) + topic['message_count']
        return total

    @property
    def message_count(self) -> int:
        """Return the messages written so far, all files together."""
        return sum(self.counts.values())

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'bag {self.path} is closed')

    def _should_split(self, log_ns: int) -> bool:
        """rosbag2's ``should_split_bagfile``, before writing a message of log time ``log_ns``."""
        if self.max_bag_size and self._current.file_size >= self.max_bag_size:
            return True
        return bool(self._max_duration_ns and self._file_start_ns is not None
                    and log_ns - self._file_start_ns > self._max_duration_ns)

    def split(self) -> pathlib.Path:
        """
        Close the current file and go on in the next one; return the file now written.

        A current file without messages is kept as it is (splitting it would leave an
        empty file in the recording).

        :raises BagError: if the writer is closed or a file cannot be written.
        """
        self._check_open()
        if self._current.message_count == 0:
            return self.file_path
        info = self.metadata()          # the whole recording, this file included
        finished = self._current.metadata()
        self._current.close(info)
        self._closed_files.append(finished)
        self._current = self._open(len(self._closed_files))
        return self.file_path

    def write_raw(self, topic: str, msg_type: str, cdr_bytes: bytes, log_time_ns: int,
                  publish_time_ns: Optional[int] = None, qos_yaml: Optional[str] = None,
                  topic_type_hash: Optional[str] = None) -> None:
        """
        Write one serialized message, into the next file where rosbag2 would split first.

        Arguments as :meth:`hydraulic_arc.bags.rosbag_mcap.BagWriter.write_raw`; the QoS
        and type hash given with a topic's first message are its channel's in every file.

        :raises BagError: if the writer is closed or the file cannot be written.
        """
        self._check_open()
        log_ns = int(log_time_ns)
        if self._should_split(log_ns):
            self.split()
        key = (topic, msg_type)
        known = self._channel_info.get(key)
        if known is None:
            known = self._channel_info[key] = (qos_yaml, topic_type_hash)
        self._current.write_raw(topic, msg_type, cdr_bytes, log_ns, publish_time_ns,
                                known[0], known[1])
        if self._file_start_ns is None or log_ns < self._file_start_ns:
            self._file_start_ns = log_ns

    def flush(self) -> None:
        """End the current chunk (see :meth:`hydraulic_arc.bags.rosbag_mcap.BagWriter.flush`)."""
        self._check_open()
        self._current.flush()

    def add_metadata(self, name: str, data: Dict[str, Any]) -> None:
        """Write a Metadata record into the current file and at the start of every next one."""
        self._check_open()
        self._records[name] = {str(k): str(v) for k, v in data.items()}
        self._current.add_metadata(name, data)

    def metadata(self) -> Dict[str, Any]:
        """
        Return the rosbag2 metadata of the whole recording so far (version 9, Jazzy).

        As rosbag2's ``SequentialWriter``: ``files`` one entry per file (path, starting
        time, duration, message count), ``relative_file_paths`` the same paths, the bag's
        starting time the earliest, its duration up to the latest message of any file, and
        ``topics_with_message_count`` each topic's count over all files.
        """
        infos = self._closed_files + [self._current.metadata()]
        if len(infos) > 1 and infos[-1]['message_count'] == 0:
            infos = infos[:-1]       # the file opened by the last split and not used
        files = [info['files'][0] for info in infos]
        used = [f for f in files if f['message_count']]
        start = min((f['starting_time']['nanoseconds_since_epoch'] for f in used), default=0)
        end = max((f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
                   for f in used), default=start)
        topics: Dict[str, Dict[str, Any]] = {}
        for info in infos:
            for topic in info['topics_with_message_count']:
                name = topic['topic_metadata']['name']
                if name in topics:
                    topics[name]['message_count'] += topic['message_count']
                else:
                    topics[name] = {'topic_metadata': dict(topic['topic_metadata']),
                                    'message_count': topic['message_count']}
        base = dict(infos[-1])
        base.update({
            'duration': {'nanoseconds': end - start},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(f['message_count'] for f in files),
            'topics_with_message_count': list(topics.values()),
            'relative_file_paths': [f['path'] for f in files],
            'files': files,
        })
        return base

    def close(self) -> None:
        """Close the current file and write ``metadata.yaml``; an unused last file goes."""
        if self._closed:
            return
        self._closed = True
        info = self.metadata()
        unused = bool(self._closed_files) and self._current.message_count == 0
        try:
            self._current.close(info)
        finally:
            if unused:
                try:
                    self._current.file_path.unlink()
                except OSError:
                    pass
        rb.write_metadata_yaml(self.path, info)
