"""What a storm cannot make the link do: more than one stream-request set per 5 s, an
unbounded STATUSTEXT queue, texts that do not fit or do not reassemble."""

from __future__ import annotations

from typing import Any

from test_link import Clock, FakeBackend, heartbeat

from companion.config import LinkConfig
from companion.io.transport import Received
from companion.link import Link
from companion.link.statustext import MAX_CHUNKS, QUEUE_MAX, TEXT_LEN, StatusTexts, encode_text
from companion.link.streams import MIN_SET_PERIOD_S


def test_a_storm_of_reboots_and_link_returns_asks_for_one_set_per_5_s() -> None:
    be, clk = FakeBackend(), Clock()
    link = Link(be, LinkConfig(), clock=clk, clock_ns=clk.ns)
    link.handle(Received(clk.t, heartbeat()))
    t0 = clk.t
    for _ in range(2000):  # 20 s: 100 "reboots" a second, the link polled every 10 ms
        clk.t += 0.01
        link.streams.ask_all(clk.t, (1, 1), "px4")
        link.handle(Received(clk.t, heartbeat()))
        link.poll()
    sets = link.streams.sets
    assert sets <= 1 + (clk.t - t0) / MIN_SET_PERIOD_S + 1e-9
    cmds = len(be.of("COMMAND_LONG"))
    assert cmds / (clk.t - t0) <= 4 * 4 / MIN_SET_PERIOD_S + 1.0  # ≤ 4 tries × 4 streams
    assert link.streams.sets_deferred > 0


def test_the_statustext_queue_is_bounded_drops_the_oldest_and_says_so() -> None:
    be = FakeBackend()
    q = StatusTexts(be)
    for k in range(40):
        q.queue(f"text {k}")
    assert len(q) == QUEUE_MAX and q.dropped == 40 - QUEUE_MAX
    t = 0.0
    while len(q):
        t += 1.0
        q.send_due(t, link_up=True)
    texts = [f["text"] for f in be.of("STATUSTEXT")]
    assert texts[0] == f"hf: {40 - QUEUE_MAX} texts dropped".encode()
    assert texts[1:] == [f"hf: text {k}".encode() for k in range(40 - QUEUE_MAX, 40)]


def _reassemble(sent: list[dict[str, Any]]) -> list[str]:
    out, parts = [], {}
    for f in sent:
        raw = f["text"]
        assert len(raw) <= TEXT_LEN
        if f["id"] == 0:
            out.append(raw.decode())
            continue
        got = parts.setdefault(f["id"], [])
        assert f["chunk_seq"] == len(got)
        got.append(raw.decode())
        if len(raw) < TEXT_LEN:
            out.append("".join(parts.pop(f["id"])))
    assert not parts  # every chunked text was ended
    return out


def test_every_length_fits_or_splits_cleanly() -> None:
    be = FakeBackend()
    q = StatusTexts(be)
    texts = ["a" * n for n in range(0, 4 * TEXT_LEN + 10)]
    for text in texts:
        q.send_now(text)
    got = _reassemble(be.of("STATUSTEXT"))
    limit = MAX_CHUNKS * TEXT_LEN - 1
    assert got == [("hf: " + t)[:limit] for t in texts]
    assert len(encode_text("x" * 46)) == 1 and len(encode_text("x" * 47)) == 2
    assert encode_text("x" * 96)[-1] == b""  # 100 bytes: an empty chunk ends it
