"""One topic of an indexed MCAP, chunk by chunk: numpy blocks where provably exact, the reference path elsewhere.

:func:`topic_items` yields, in the library reader's order (chunks in summary
order, records in chunk order), either a :class:`~fasttok.readers.assemble.Block`
of decoded rows (a chunk whose messages, per channel, match a fixed CDR layout:
:mod:`fasttok.readers.cdr_layout`) or ``(channel, log_ns, payload)`` for each
message of a chunk that does not, to be decoded the reference way. A chunk
whose records cannot be indexed with numpy (:mod:`fasttok.readers.mcap_chunks`
returns None) is read by the ``mcap`` library itself. :func:`first_payload`
finds a topic's first message the same way, reading only the chunks before it.
"""

from __future__ import annotations

from typing import Any, BinaryIO, Callable, Iterator

import numpy as np

from fasttok.readers.assemble import Block
from fasttok.readers.cdr_layout import Layout, decode_rows, find_layout, matches
from fasttok.readers.mcap_chunks import Chunk, Messages, chunk_messages, matching_chunks, payloads, read_chunk


def _library_chunk(fh: BinaryIO, ci: Any, wanted: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """(channel id, log_ns, payload) of one chunk's wanted messages, parsed by the ``mcap`` library."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk as McapChunk, Message
    from mcap.stream_reader import breakup_chunk

    fh.seek(ci.chunk_start_offset + 1 + 8)
    chunk = McapChunk.read(ReadDataStream(fh))
    for rec in breakup_chunk(chunk):
        if isinstance(rec, Message) and rec.channel_id in wanted:
            yield rec.channel_id, rec.log_time, rec.data


def _block(chunk: Chunk, msgs: Messages, layouts: dict[int, Layout], channels: dict[int, Any],
           decoder: Callable[[Any], Callable[[bytes], Any]], extractor: Any) -> Block | None:
    """The chunk's messages as one block when every channel's messages match a fixed layout, else None."""
    n = len(msgs.start)
    values = np.empty((n, extractor.dims), dtype=np.float64)
    header: np.ndarray | None = np.empty(n, dtype=np.int64) if extractor.stamp is not None else None
    chans = np.unique(msgs.channel).tolist()
    for cid in chans:
        rows = np.arange(n) if len(chans) == 1 else np.flatnonzero(msgs.channel == cid)
        lengths = msgs.length[rows]
        width = int(lengths[0])
        if not (lengths == width).all():
            return None
        block = payloads(chunk, msgs, rows, width)
        layout = layouts.get(cid)
        if layout is None or not matches(layout, block):
            start = int(msgs.start[rows[0]])
            layout = find_layout(chunk.data[start : start + width], decoder(channels[cid]), extractor)
            if layout is None or not matches(layout, block):
                return None
            layouts[cid] = layout
        vals, stamps = decode_rows(layout, block)
        values[rows] = vals
        if header is not None:
            if stamps is None:
                return None
            header[rows] = stamps
    return Block(values, msgs.log_time, header)


def topic_items(fh: BinaryIO, summary: Any, channel_ids: set[int], channels: dict[int, Any],
                decoder: Callable[[Any], Callable[[bytes], Any]], extractor: Any) -> Iterator[Block | tuple[int, int, bytes]]:
    """The topic's messages in the library reader's order: blocks (given an ``extractor``) or single messages.

    ``decoder(channel)``: the reference bytes → message function of a channel; ``channels``: id → Channel.
    """
    layouts: dict[int, Layout] = {}
    for ci in matching_chunks(summary, channel_ids):
        chunk = read_chunk(fh, ci)
        msgs = chunk_messages(chunk, channel_ids) if chunk is not None else None
        if chunk is None or msgs is None:
            yield from _library_chunk(fh, ci, channel_ids)
            continue
        if len(msgs.start) == 0:
            continue
        if extractor.dims > 0:
            block = _block(chunk, msgs, layouts, channels, decoder, extractor)
            if block is not None:
                yield block
                continue
        data = chunk.data
        for start, length, cid, t in zip(msgs.start.tolist(), msgs.length.tolist(), msgs.channel.tolist(),
                                         msgs.log_time.tolist()):
            yield cid, t, data[start : start + length]


def first_payload(fh: BinaryIO, summary: Any, channel_ids: set[int]) -> tuple[int, int, bytes] | None:
    """(channel id, log_ns, payload) of the first message of ``channel_ids`` in the library reader's order."""
    for ci in matching_chunks(summary, channel_ids):
        chunk = read_chunk(fh, ci)
        msgs = chunk_messages(chunk, channel_ids) if chunk is not None else None
        if chunk is None or msgs is None:
            for item in _library_chunk(fh, ci, channel_ids):
                return item
            continue
        if len(msgs.start):
            start, length = int(msgs.start[0]), int(msgs.length[0])
            return int(msgs.channel[0]), int(msgs.log_time[0]), chunk.data[start : start + length]
    return None
