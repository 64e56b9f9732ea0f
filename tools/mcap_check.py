#!/usr/bin/env python3
"""Independent check that a non-Rust MCAP reader accepts our files.

    python3 tools/mcap_check.py FILE.mcap [FILE2.mcap ...]

Creates tools/.venv on first use (python3 -m venv + the pinned packages of
tools/requirements-check.txt from PyPI) and re-executes itself inside it.
For each file it:

  * reads it linearly with mcap.stream_reader.StreamReader(validate_crcs=True)
    (chunk and data-section CRCs), and checks the summary-section CRC of the
    footer and the CRC of every attachment (found through the summary);
  * opens it with mcap.reader.make_reader(validate_crcs=True), requires every
    channel to have a protobuf schema and protobuf message encoding, and
    decodes EVERY message through its embedded schema with
    mcap_protobuf.decoder.DecoderFactory, in log-time order;
  * checks log_time == publish_time for every message, forward times
    non-decreasing, message counts equal across the passes and the Statistics
    record, and metadata/attachment counts equal to their indexes;
  * reads it again with reverse=True and checks that the sequence is exactly
    the forward one reversed (count equal, times non-increasing, and the same
    messages at each time);

and prints one line per file (topics with counts). Exit status: 0 if every
file passed, 1 if any failed (a message on stderr says why), 2 on usage or
setup errors.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
VENV = os.path.join(HERE, ".venv")
REQUIREMENTS = os.path.join(HERE, "requirements-check.txt")
MARKER = os.path.join(VENV, ".pignav-requirements.sha256")


def _venv_python() -> str:
    if os.name == "nt":
        return os.path.join(VENV, "Scripts", "python.exe")
    return os.path.join(VENV, "bin", "python")


def _requirements_hash() -> str:
    with open(REQUIREMENTS, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _in_venv() -> bool:
    return os.path.realpath(sys.prefix) == os.path.realpath(VENV)


def _run_quiet(cmd: list[str], what: str) -> None:
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout)
        sys.stderr.write(f"mcap_check: {what} failed (exit {proc.returncode})\n")
        sys.exit(2)


def ensure_venv(script: str | None = None) -> None:
    """Creates/updates tools/.venv and re-executes `script` (default: this
    one) inside it, with the same arguments."""
    want = _requirements_hash()
    have = None
    if os.path.exists(MARKER):
        with open(MARKER) as f:
            have = f.read().strip()
    if have != want:
        if not os.path.exists(_venv_python()):
            _run_quiet([sys.executable, "-m", "venv", VENV], "creating the venv " + VENV)
        _run_quiet(
            [_venv_python(), "-m", "pip", "install", "-q", "--disable-pip-version-check",
             "-r", REQUIREMENTS],
            "installing " + REQUIREMENTS,
        )
        with open(MARKER, "w") as f:
            f.write(want + "\n")
    if not _in_venv():
        py = _venv_python()
        os.execv(py, [py, os.path.abspath(script or __file__), *sys.argv[1:]])


class CheckError(Exception):
    pass


def check_file(path: str) -> str:
    import struct
    import zlib
    from array import array
    from collections import Counter

    from mcap.reader import make_reader
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap_protobuf.decoder import DecoderFactory

    if not os.path.isfile(path):
        raise CheckError("no such file")
    size = os.path.getsize(path)

    # 1. Linear read of the whole file with chunk and data-section CRCs.
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    linear_count = 0
    linear_metadata = 0
    linear_attachments = 0
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Message):
                    linear_count += 1
                    if rec.channel_id not in channels:
                        raise CheckError(
                            f"message at t={rec.log_time} ns on undefined channel {rec.channel_id}")
                    if rec.log_time != rec.publish_time:
                        raise CheckError(
                            f"topic {channels[rec.channel_id].topic} at t={rec.log_time} ns: "
                            f"publish_time {rec.publish_time} != log_time")
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    linear_metadata += 1
                elif isinstance(rec, Attachment):
                    linear_attachments += 1
        except CheckError:
            raise
        except Exception as e:  # noqa: BLE001 - any reader failure is a check failure
            why = f"{type(e).__name__}: {e}"
            if type(e).__name__ == "EndOfFile":
                why = (f"the file ends ({size} bytes) in the middle of a record: truncated "
                       f"after {linear_count} messages")
            raise CheckError(f"linear read (StreamReader, validate_crcs=True): {why}") from e

    # 2. Summary CRC (the Python reader does not check it): crc32 over the
    #    summary section up to and including the footer's summary_offset_start.
    with open(path, "rb") as f:
        f.seek(size - 8 - 29)
        footer = f.read(29)
        opcode, _length, summary_start, _offset_start, summary_crc = struct.unpack(
            "<BQQQI", footer)
        if opcode != 0x02:
            raise CheckError("no footer record before the end magic")
        if summary_start == 0:
            raise CheckError("the file has no summary section")
        if summary_crc != 0:
            f.seek(summary_start)
            remaining = size - 8 - 4 - summary_start
            crc = 0
            while remaining > 0:
                block = f.read(min(remaining, 1 << 20))
                if not block:
                    raise CheckError("summary section cut short")
                crc = zlib.crc32(block, crc)
                remaining -= len(block)
            if crc != summary_crc:
                raise CheckError(f"summary CRC mismatch: footer {summary_crc:08x}, "
                                 f"computed {crc:08x}")

    # 3. Indexed read, decoding every message through its embedded schema.
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            raise CheckError("the file has no summary section")
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            if ch.schema_id == 0 or sch is None:
                raise CheckError(f"channel {ch.id} (topic {ch.topic}) has no schema")
            if sch.encoding != "protobuf":
                raise CheckError(
                    f"topic {ch.topic}: schema {sch.name} has encoding {sch.encoding!r}, "
                    "not 'protobuf'")
            if ch.message_encoding != "protobuf":
                raise CheckError(
                    f"topic {ch.topic}: message encoding {ch.message_encoding!r}, not 'protobuf'")
            if not sch.name or "." not in sch.name:
                raise CheckError(f"topic {ch.topic}: schema name {sch.name!r} is not qualified")
        for cid, ch in channels.items():
            if cid not in summary.channels:
                raise CheckError(f"channel {cid} (topic {ch.topic}) is missing from the summary")

        times = array("Q")
        keys = array("Q")  # channel_id << 32 | sequence
        by_topic: Counter[str] = Counter()
        last = -1
        try:
            for schema, channel, message, decoded in reader.iter_decoded_messages(
                    log_time_order=True):
                t = message.log_time
                if decoded is None:
                    raise CheckError(f"topic {channel.topic} at t={t} ns: not decoded")
                if type(decoded).DESCRIPTOR.full_name != schema.name:
                    raise CheckError(f"topic {channel.topic} at t={t} ns: decoded as "
                                     f"{type(decoded).DESCRIPTOR.full_name}, schema {schema.name}")
                if message.publish_time != t:
                    raise CheckError(f"topic {channel.topic} at t={t} ns: publish_time "
                                     f"{message.publish_time} != log_time")
                if t < last:
                    raise CheckError(f"topic {channel.topic} at t={t} ns: forward log-time "
                                     f"order broken (previous t={last} ns)")
                last = t
                times.append(t)
                keys.append(channel.id << 32 | message.sequence)
                by_topic[channel.topic] += 1
        except CheckError:
            raise
        except Exception as e:  # noqa: BLE001
            at = f" after t={last} ns" if last >= 0 else ""
            raise CheckError(f"indexed decoding read{at}: {type(e).__name__}: {e}") from e
        n = len(times)
        if n != linear_count:
            raise CheckError(f"indexed read gave {n} messages, linear read {linear_count}")
        stats = summary.statistics
        if stats is not None:
            if stats.message_count != n:
                raise CheckError(f"Statistics say {stats.message_count} messages, read {n}")
            counts = Counter()
            for cid, c in stats.channel_message_counts.items():
                counts[summary.channels[cid].topic if cid in summary.channels else cid] += c
            if counts != by_topic:
                raise CheckError(f"Statistics per-channel counts {dict(counts)} != read "
                                 f"{dict(by_topic)}")
            if n and (stats.message_start_time != times[0]
                      or stats.message_end_time != times[-1]):
                raise CheckError("Statistics start/end times differ from the messages")

        # 4. Reverse read: exactly the forward order reversed.
        i = n
        group_t = None
        fwd_group: Counter[int] = Counter()
        rev_group: Counter[int] = Counter()
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=True,
                                                                  reverse=True):
                t = message.log_time
                i -= 1
                if i < 0:
                    raise CheckError("reverse read gave more messages than the forward read")
                if times[i] != t:
                    raise CheckError(f"reverse read: message {n - 1 - i} has t={t} ns, forward "
                                     f"order reversed has t={times[i]} ns")
                if t != group_t:
                    if fwd_group != rev_group:
                        raise CheckError(f"reverse read: different messages at t={group_t} ns")
                    fwd_group.clear()
                    rev_group.clear()
                    group_t = t
                fwd_group[keys[i]] += 1
                rev_group[channel.id << 32 | message.sequence] += 1
        except CheckError:
            raise
        except Exception as e:  # noqa: BLE001
            raise CheckError(f"reverse read: {type(e).__name__}: {e}") from e
        if fwd_group != rev_group:
            raise CheckError(f"reverse read: different messages at t={group_t} ns")
        if i != 0:
            raise CheckError(f"reverse read gave {n - i} messages, forward {n}")

        # 5. Metadata and attachments through their indexes, attachment CRCs.
        if len(summary.metadata_indexes) != linear_metadata:
            raise CheckError(f"{len(summary.metadata_indexes)} metadata indexes, "
                             f"{linear_metadata} metadata records")
        if len(summary.attachment_indexes) != linear_attachments:
            raise CheckError(f"{len(summary.attachment_indexes)} attachment indexes, "
                             f"{linear_attachments} attachment records")
        try:
            n_meta = sum(1 for _ in reader.iter_metadata())
        except Exception as e:  # noqa: BLE001
            raise CheckError(f"reading metadata by index: {type(e).__name__}: {e}") from e
        if n_meta != linear_metadata:
            raise CheckError(f"read {n_meta} metadata records by index, {linear_metadata} "
                             "linearly")
        for idx in summary.attachment_indexes:
            f.seek(idx.offset)
            raw = f.read(idx.length)
            if len(raw) != idx.length or raw[0] != 0x09:
                raise CheckError(f"attachment {idx.name!r}: index does not point at it")
            (saved,) = struct.unpack("<I", raw[-4:])
            if saved != 0 and zlib.crc32(raw[9:-4]) != saved:
                raise CheckError(f"attachment {idx.name!r}: CRC mismatch")

    topics = " ".join(f"{t}={c}" for t, c in sorted(by_topic.items()))
    span = f", t=[{times[0]}, {times[-1]}] ns" if n else ""
    return (f"{n} messages{span}, {len(summary.chunk_indexes)} chunks, "
            f"{linear_metadata} metadata, {linear_attachments} attachments; {topics}")


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        sys.stderr.write(__doc__)
        return 2
    failed = 0
    for path in argv:
        try:
            line = check_file(path)
        except CheckError as e:
            failed += 1
            sys.stderr.write(f"FAIL {path}: {e}\n")
        except Exception as e:  # noqa: BLE001 - report, never crash without naming the file
            failed += 1
            sys.stderr.write(f"FAIL {path}: {type(e).__name__}: {e}\n")
        else:
            print(f"OK {path}: {line}", flush=True)
    if failed:
        sys.stderr.write(f"mcap_check: {failed} of {len(argv)} file(s) failed\n")
        return 1
    return 0


if __name__ == "__main__":
    if sys.version_info < (3, 9):
        sys.stderr.write("mcap_check: needs Python >= 3.9\n")
        sys.exit(2)
    ensure_venv()
    sys.exit(main(sys.argv[1:]))
