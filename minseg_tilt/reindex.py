"""
``reindex``: close a bag a crash left, as ``ros2 bag reindex`` does and more.

Reads every complete message of the bag folder's storage files
(:mod:`minseg_tilt.bag_recovery`: a summary-less or cut ``.mcap``, a ``.db3`` with an
uncommitted transaction), writes them in their stored order, byte for byte, to a new storage
file of the same format with its summary, and writes the missing ``metadata.yaml`` (rosbag2
version 9, as Jazzy's ``ros2 bag`` writes it). The original files move to
``BAG/reindex_backup/``, so nothing is deleted; the repaired bag opens in ``ros2 bag info``,
``rosbags`` and ``analyze`` without a warning.

Usage: ``reindex BAG``; exit 0 repaired or already whole, 1 nothing to recover or a write
error, 2 usage error.
"""

import argparse
import pathlib
import sqlite3
import sys
import tempfile

from minseg_tilt.bag_format import BAG_VERSION, STORAGES
from minseg_tilt.bag_recovery import (describe, recover, Recovery, RecoveryError,
                                      SIDE_FILES, storage_files, Topic)
from rosbags.rosbag2 import Writer, WriterError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

BACKUP = 'reindex_backup'


class ReindexError(Exception):
    """The bag cannot be reindexed; the message says why in one line."""


def _definition(topic: Topic, known) -> dict:
    """Return the add_connection keywords that give ``topic`` its definition and hash."""
    if topic.msgdef and topic.type_hash:
        return {'msgdef': topic.msgdef, 'rihs01': topic.type_hash}
    if topic.msgtype in known.types:
        return {'typestore': known}
    if topic.msgdef and topic.msgdef_encoding == 'ros2msg':
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(topic.msgdef, topic.msgtype))
        return {'msgdef': topic.msgdef, 'rihs01': store.hash_rihs01(topic.msgtype)}
    raise ReindexError(f'{topic.name}: the bag holds no definition of {topic.msgtype}')


def write_bag(path: pathlib.Path, storage: str, recoveries: list[Recovery]) -> None:
    """Write the recovered topics and messages, in their order, as a new bag at ``path``."""
    known = get_typestore(Stores.ROS2_JAZZY)
    writer = Writer(path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
    writer.open()
    try:
        connections = {}
        for recovery in recoveries:
            for topic in recovery.topics:
                if topic.name in connections:
                    continue
                try:
                    definition = _definition(topic, known)
                except Exception as error:  # noqa: BLE001 - a definition rosbags cannot parse
                    if isinstance(error, ReindexError):
                        raise
                    raise ReindexError(f'{topic.name}: cannot read the definition of '
                                       f'{topic.msgtype} ({error})') from None
                connections[topic.name] = writer.add_connection(
                    topic.name, topic.msgtype, serialization_format=topic.serialization_format,
                    offered_qos_profiles=parse_qos(topic.offered_qos_profiles), **definition)
        for recovery in recoveries:
            for message in recovery.messages:
                writer.write(connections[message.topic.name], message.log_time_ns,
                             message.data)
    except BaseException:
        writer.abort()
        raise
    writer.close()


def reindex(bag: pathlib.Path) -> str:
    """
    Repair the bag folder ``bag`` in place; return one line saying what was done.

    Raise ReindexError (nothing recoverable, not a folder) or OSError (a write failed).
    """
    if not bag.is_dir():
        hint = (f'; give the folder that holds it: reindex {bag.parent}' if bag.is_file()
                else '')
        raise ReindexError(f'{bag}: not a bag folder{hint}')
    try:
        recoveries = recover(bag)
    except RecoveryError as error:
        raise ReindexError(f'{bag}: {error}') from None
    if (bag / 'metadata.yaml').exists() and all(r.complete for r in recoveries):
        return f'{bag}: already whole (metadata.yaml and closed storage); nothing to do'
    backup = bag / BACKUP
    if backup.exists():
        raise ReindexError(f'{backup} exists already (an earlier reindex?); move it away first')
    storages = {r.storage for r in recoveries}
    if len(storages) > 1:
        raise ReindexError(f'{bag}: holds both .mcap and .db3 storage; a bag has one format, '
                           'move the files of the other away first')
    (storage,) = storages
    with tempfile.TemporaryDirectory(prefix='.reindex-', dir=bag) as scratch:
        # the storage file is named for the folder: the resolved name ('.' has none)
        fresh = pathlib.Path(scratch) / bag.resolve().name
        try:
            write_bag(fresh, storage, recoveries)
        except WriterError as error:
            raise ReindexError(f'{bag}: cannot write the repaired bag: {error}') from None
        backup.mkdir()
        originals = list(storage_files(bag))
        originals += [f.with_name(f.name + side) for f in originals
                      for side in (*SIDE_FILES, '-shm') if f.with_name(f.name + side).exists()]
        if (bag / 'metadata.yaml').exists():
            originals.append(bag / 'metadata.yaml')
        for original in originals:
            original.rename(backup / original.name)
        written = [f for f in fresh.iterdir() if f.name != 'metadata.yaml']
        for new in written:
            new.rename(bag / new.name)
        (fresh / 'metadata.yaml').rename(bag / 'metadata.yaml')
    names = ', '.join(f.name for f in written)
    return (f'{bag}: wrote {names} and metadata.yaml, {describe(recoveries)}; the original '
            f'files are in {backup}')


def main(args: list[str] | None = None) -> None:
    """Run the command line tool: one line of result, or one line of error."""
    parser = argparse.ArgumentParser(
        prog='reindex', description='Close a bag a crash left: rewrite its storage file with '
        'every complete message and write its metadata.yaml (originals kept in '
        f'BAG/{BACKUP}/).')
    parser.add_argument('bag', help='the bag folder')
    options = parser.parse_args(sys.argv[1:] if args is None else args)
    try:
        print(f'reindex: {reindex(pathlib.Path(options.bag))}')
    except (ReindexError, OSError, sqlite3.DatabaseError) as error:
        reason = error if isinstance(error, ReindexError) else (
            f'{options.bag}: {getattr(error, "strerror", None) or error}')
        print(f'reindex: {reason}', file=sys.stderr)
        sys.exit(1)
    sys.exit(0)


if __name__ == '__main__':
    main()
