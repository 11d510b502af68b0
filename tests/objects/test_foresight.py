"""Training foresight (kppaf_core/objects/foresight.py): the dead PAF edges and confusable keypoints that
follow from a mesh's shape symmetries, checked against what `kppaf eval --edges` measured on the shipped
YCB-Video sets (README, "Why the shapes' symmetries")."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.foresight import foresight, propose_edges, shape_symmetries
from kppaf_core.objects.symmetry import SymmetrySuggestion, continuous_from_bop, n_fold

REPO = Path(__file__).resolve().parents[2]
SETS = REPO / "keypoint_sets" / "ycbv"
YCB_MODELS = REPO.parent / "shared" / "ycb_models"
needs_meshes = pytest.mark.skipif(not YCB_MODELS.is_dir(), reason=f"{YCB_MODELS} is absent")


@lru_cache(maxsize=None)
def _shape(mesh_path: Path):
    from kppaf_core.objects.mesh import diameter, load_mesh

    loaded = load_mesh(mesh_path, "m")
    return shape_symmetries(loaded.mesh), diameter(loaded.vertices_mm)


def _foresight(path: Path):
    ks = kps.load(path)
    suggestions, d = _shape((path.parent / ks.mesh.file).resolve())
    cont = continuous_from_bop([s.model_dump() for s in ks.symmetries_continuous])
    return ks, foresight(ks.xyz(), ks.edges, suggestions, diameter_mm=d, declared_discrete=ks.discrete_symmetries(),
                         declared_continuous=cont)


@needs_meshes
def test_the_sugar_box_loses_exactly_edges_1_3_5_7_to_its_long_axis_half_turn():
    ks, f = _foresight(SETS / "004_sugar_box.json")
    assert f.dead_edges == (1, 3, 5, 7)
    killers = f.undeclared_with_dead_edges()
    assert len(killers) == 1
    long_axis = killers[0]
    assert long_axis.kind == "discrete" and long_axis.label.startswith("half turn")
    assert abs(long_axis.axis[2]) > 0.99  # the box's long axis is its z
    assert long_axis.reversed_edges == (1, 3, 5, 7)
    # kp7 -> kp3 becomes kp3 -> kp7 (README), and every keypoint is confusable with its partner.
    assert ks.edges[1] == (7, 3) and long_axis.keypoint_map[7] == 3 and long_axis.keypoint_map[3] == 7
    assert len(long_axis.confusable) == 8
    # The other eight edges land on other edges of the box.
    assert {e for e, _ in long_axis.mapped_edges} == set(range(12)) - {1, 3, 5, 7}
    # The proposal: 12 edges, connected, none that any of the three half turns reverses.
    prop = f.proposed_edges
    assert prop is not None and len(prop) == 12 and not kps.graph_problems(ks.names(), list(prop))
    again = foresight(ks.xyz(), prop, _shape((SETS / ks.mesh.file).resolve())[0], diameter_mm=200.0)
    assert again.dead_edges == ()


@needs_meshes
def test_the_master_chef_can_loses_every_edge_to_its_axis():
    _, f = _foresight(SETS / "002_master_chef_can.json")
    assert f.dead_edges == tuple(range(12))
    cont = [e for e in f.effects if e.kind == "continuous"]
    assert len(cont) == 1 and len(cont[0].confusable) == 8
    # No edge graph survives a continuous axis: the only remedy is to declare it.
    assert f.proposed_edges is None and "declare" in f.why_no_proposal


@needs_meshes
def test_the_potted_meat_can_loses_the_edges_its_half_turn_reverses():
    """The shape's half turn about the can's axis reverses edges 6 and 9; `kppaf eval --edges` measured
    every edge of this can under 0.1, so more than the shape's symmetry at 1 % tolerance is at work there."""
    ks, f = _foresight(SETS / "010_potted_meat_can.json")
    assert f.dead_edges == (6, 9)
    (turn,) = f.effects
    for j in turn.reversed_edges:
        a, b = ks.edges[j]
        assert (turn.keypoint_map[a], turn.keypoint_map[b]) == (b, a)


@needs_meshes
def test_nothing_is_dead_on_the_shape_symmetric_sets():
    shape_sets = sorted((SETS / "shape_symmetric").glob("*.json"))
    assert len(shape_sets) >= 5
    for path in shape_sets:
        _, f = _foresight(path)
        assert f.dead_edges == (), path
        # What they declare is what kills edges on the plain sets.
        assert all(e.declared for e in f.effects if e.reversed_edges), path


def test_rules_on_a_made_up_square():
    """Four keypoints on a square: a half turn about z swaps opposite corners."""
    xyz = np.array([[10.0, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0]])
    turn = SymmetrySuggestion("discrete", np.array([0.0, 0, 1]), np.zeros(3), 2, 0.5, n_fold([0, 0, 1], 2))
    f = foresight(xyz, [(0, 2), (0, 1), (1, 2)], [turn], diameter_mm=20.0)
    e = f.effects[0]
    assert e.keypoint_map == (2, 3, 0, 1)
    assert e.reversed_edges == (0,) and f.dead_edges == (0,)
    assert e.mapped_edges == ()  # 0-1 lands on 2-3, which is no edge of this graph
    # Declared, nothing is dead.
    declared = foresight(xyz, [(0, 2)], [turn], diameter_mm=20.0, declared_discrete=turn.transforms)
    assert declared.effects[0].declared and declared.dead_edges == ()
    # The proposal avoids the diagonals 0-2 and 1-3; with only 4 allowed pairs it has 4 edges.
    prop, why = propose_edges(xyz, f.effects, n_edges=12)
    assert why is None and set(prop) == {(0, 1), (1, 2), (2, 3), (0, 3)}
    with pytest.raises(ValueError, match=r"edges\[0\]"):
        foresight(xyz, [(0, 9)], [turn], diameter_mm=20.0)
