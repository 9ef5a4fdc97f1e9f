"""The heap alive when a run starts is kept out of the garbage collector's passes during
the run (``run.frozen_heap``): a full collection then examines only what the run
allocated, not the ~150 000 objects of Drake, numba and the diagram (a full pass over
those took 90-130 ms here, dozens of 500 Hz control periods)."""
import gc

from catheter_drake.scenario import load_scenario
from catheter_drake.systems.run import frozen_heap, run_scenario


class _Node:
    def __init__(self):
        self.other = self


def _tracked(obj) -> bool:
    return any(o is obj for o in gc.get_objects())


def test_frozen_heap_hides_the_old_heap_and_still_collects_the_new_garbage():
    old = _Node()                      # alive before the block: frozen inside it
    assert _tracked(old) and gc.get_freeze_count() == 0
    with frozen_heap():
        assert gc.get_freeze_count() > 0 and not _tracked(old)
        _Node()                        # a cycle that is garbage at once
        assert gc.collect() >= 1       # the run's own garbage is still collected
    assert gc.get_freeze_count() == 0 and _tracked(old)   # handed back


def test_run_scenario_runs_with_the_start_heap_frozen(tmp_path):
    seen = []

    def watch(phase, info):
        if phase == "start":
            seen.append(gc.get_freeze_count())
    thresholds = gc.get_threshold()
    gc.callbacks.append(watch)
    gc.set_threshold(50)               # a young collection every 50 allocations: some fall in the loop
    try:
        run_scenario(load_scenario("tracking_rigid_1p2"), tmp_path, duration=0.3, progress=False)
    finally:
        gc.set_threshold(*thresholds)
        gc.callbacks.remove(watch)
    frozen = [n for n in seen if n > 0]
    assert frozen and min(frozen) > 10_000, (len(seen), frozen[:5])   # (collections seen in the loop)
    assert gc.get_freeze_count() == 0
