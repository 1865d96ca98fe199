"""The shared version check: few queries for many callers, and never an answer older than the call."""

from __future__ import annotations

import asyncio

import pytest

from roar.api.knowledge_cache import SharedCheck


class Clock:
    """A stand-in for the version query: each run returns the tick at which it started."""

    def __init__(self, fail_on: set[int] | None = None) -> None:
        self.tick = 0
        self.runs = 0
        self.fail_on = fail_on or set()

    async def read(self) -> int:
        self.runs += 1
        started = self.tick
        await asyncio.sleep(0.01)
        if self.runs in self.fail_on:
            raise RuntimeError(f"run {self.runs} failed")
        return started


def test_callers_share_runs_and_each_sees_a_run_that_started_after_its_call():
    clock = Clock()
    check = SharedCheck(clock.read)

    async def caller(delay: float) -> tuple[int, int]:
        await asyncio.sleep(delay)
        clock.tick += 1
        called_at = clock.tick
        return called_at, await check()

    async def main() -> list[tuple[int, int]]:
        return await asyncio.gather(*(caller(i * 0.001) for i in range(64)))

    answers = asyncio.run(main())
    assert all(seen >= called for called, seen in answers)  # the run began after the call
    assert clock.runs < 16  # 64 callers over ~64 ms, runs of 10 ms: a few runs serve them all


def test_a_failed_run_reaches_its_callers_only_and_the_next_run_recovers():
    clock = Clock(fail_on={1})
    check = SharedCheck(clock.read)

    async def main() -> tuple[list[object], int]:
        first = await asyncio.gather(check(), check(), return_exceptions=True)
        return first, await check()

    first, after = asyncio.run(main())
    assert all(isinstance(result, RuntimeError) for result in first)
    assert after == 0 and clock.runs == 2


def test_a_cancelled_caller_does_not_cancel_the_others():
    clock = Clock()
    check = SharedCheck(clock.read)

    async def main() -> int:
        doomed = asyncio.ensure_future(check())
        survivor = asyncio.ensure_future(check())
        await asyncio.sleep(0)
        doomed.cancel()
        with pytest.raises(asyncio.CancelledError):
            await doomed
        return await survivor

    assert asyncio.run(main()) == 0


def test_a_known_name_is_answered_after_the_cache_forgot_every_spelling(api):
    """Issue 23: past MAX_SPELLINGS remembered spellings the cache emptied itself, then looked up a spelling of
    the same request it had just forgotten: a KeyError, a 500 from /v1/replacements, no key needed."""
    from roar.api.knowledge_cache import MAX_SPELLINGS

    with api.client() as http:
        http.post("/v1/observations", json={"observations": [
            {"kind": "action_object", "action": "cut", "object": "knife", "relation": True}]},
            headers={"X-API-Key": api.key})  # fmt: skip
        asked = {"missing": "Knife ", "required": [{"action": "cut"}]}
        assert http.post("/v1/replacements", json=asked).status_code == 200  # "Knife " is remembered
        for turn in range(MAX_SPELLINGS // 1000 + 1):
            names = [f"thing {turn}-{i}" for i in range(1000)]
            assert http.post("/v1/replacements", json={**asked, "candidates": names}).status_code == 200
        answer = http.post("/v1/replacements", json={**asked, "candidates": ["Knife ", "spoon"]})
        assert answer.status_code == 200, answer.text
        assert answer.json()["missing"] == "knife"
