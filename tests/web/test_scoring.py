"""The inspection page's background scoring: frames go through the network in batches, the next batch's pass
run while this one is scored (the speed is `kppaf bench --only scoring`); what it computes must be what one
frame at a time computes, and a failing batch must not stop it."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from web_support import BOX_CHECKPOINT, box_dataset, one_torch_thread

from kppaf_core.data.bop import BopDataset
from kppaf_web.scoring import ScoreBoard


def scored(root, score_batch, monkeypatch):
    """An inspector of ``root`` whose background scoring has finished, and the batches its networks ran."""
    from kppaf_web.inspector import Inspector
    from kppaf_web.networks import Networks

    calls = []
    compute_many = Networks.compute_many

    def recorded(self, refs):
        calls.append([r.id for r in refs])
        return compute_many(self, refs)

    with monkeypatch.context() as m:
        m.setattr(Networks, "compute_many", recorded)
        insp = Inspector(root, checkpoints=[BOX_CHECKPOINT], splits=BopDataset(root).splits(),
                         score_batch=score_batch)
    insp.start()
    assert insp.wait_scored(timeout=300)
    insp.stop()
    return insp, calls


def test_batched_background_scoring_scores_as_one_frame_at_a_time(tmp_path_factory, monkeypatch):
    root = box_dataset(tmp_path_factory)
    with one_torch_thread():
        one, calls_one = scored(root, None, monkeypatch)
        three, calls = scored(root, 3, monkeypatch)
    ids = [r.id for r in one.refs]
    assert calls_one == [] and calls == [ids[i:i + 3] for i in range(0, len(ids), 3)]  # every frame, in batches
    for fid in ids:
        a, b = one.board.stats(fid), three.board.stats(fid)
        assert a is not None and b is not None
        assert (a.num_pred, a.failed, a.missed) == (b.num_pred, b.failed, b.missed)
        assert (a.error is None) == (b.error is None)
        if a.error is not None:
            assert a.error == pytest.approx(b.error, rel=1e-3, abs=1e-3)
        pa, pb = one.board.get(one.ref(fid))[0], three.board.get(three.ref(fid))[0]
        assert [i.obj_id for i in pa.instances] == [i.obj_id for i in pb.instances]
        for x, y in zip(pa.instances, pb.instances):
            assert (x.pose is None) == (y.pose is None)
            if x.pose is not None:
                np.testing.assert_allclose(x.pose.t_cam_obj_mm, y.pose.t_cam_obj_mm, atol=0.1)
    assert sum(one.board.stats(f).num_pred for f in ids) > 0  # the box is found: the comparison means something


def test_a_failing_network_pass_does_not_stop_the_scoring():
    done, lock = [], threading.Lock()

    class Ref:
        def __init__(self, i):
            self.id = f"f{i}"

    def compute(ref):
        with lock:
            done.append(ref.id)
        return object(), None, [], None

    def prepare(refs):
        if refs[0].id == "f0":
            raise RuntimeError("the batch's network pass failed")

    refs = [Ref(i) for i in range(7)]
    board = ScoreBoard(refs, compute, keep=True, prepare=prepare, batch_size=3)
    board.start()
    assert board.wait(timeout=30)
    board.stop()
    assert sorted(done) == sorted(r.id for r in refs) and board.num_scored() == 7


def test_the_summary_reads_the_frames_scored_not_every_frame():
    """``scored`` (each /api/summary poll) must not walk the session's frames: at 100,000 frames that walk
    made a FrameRef per frame under the board's lock (0.25 s a poll)."""

    class Ref:
        def __init__(self, i):
            self.id = f"f{i}"

    class Untouchable(list):
        def __iter__(self):
            raise AssertionError("scored() walked every frame")

    made = [Ref(i) for i in range(1000)]
    board = ScoreBoard(Untouchable(made), lambda ref: (object(), None, [ref.id + "-score"], None), keep=True)
    board.get(made[7])
    board.get(made[3])
    refs, scores = board.scored()
    assert [r.id for r in refs] == ["f7", "f3"] and scores == ["f7-score", "f3-score"]  # the order scored
