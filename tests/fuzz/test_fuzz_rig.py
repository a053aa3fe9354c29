"""Fuzz frames through both nodes' full ticks: nothing escapes, every frame is classified and counted."""

from __future__ import annotations

from hil.fuzz.frames import MUTATIONS
from hil.fuzz.rig import fuzz_rig


def test_a_short_fuzz_run_through_both_nodes_escapes_nothing_and_counts_every_frame() -> None:
    n = 4000
    result = fuzz_rig(n, seed=11, frames_per_tick=20)
    assert result.escaped == 0, [r.first_traceback for r in result.nodes]
    assert sum(result.made.values()) == n and all(result.made[m] > 0 for m in MUTATIONS)
    for node in result.nodes:
        assert node.classified == n, node.name
        assert sum(node.by_status.values()) == n
        assert sum(sum(row.values()) for row in node.by_mutation.values()) == n
        assert node.ticks >= n // 20  # the node ticked through the whole stream
        # Its codec counted the fuzz frames and the peer's genuine frames: at least the fuzz frames.
        assert sum(node.frames_total.values()) - node.frames_total.get("tx_error", 0) > n
        # Masquerades with a consistent CRC and a fresh counter get through: that is what it measures.
        assert node.by_mutation["masquerade"].get("ok", 0) > 0
        assert node.by_mutation["remote"] == {"not_data": result.made["remote"]}
    # Fuzzed feedback made the controller's health monitor act.
    assert result.nodes[0].state["health events"] > 0
