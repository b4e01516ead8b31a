"""World state (groups move rigidly, critical states checked) and product storage (persistence, resume)."""

from __future__ import annotations

import numpy as np
import pytest

from flexasm.errors import ConfigError
from flexasm.geometry import se3
from flexasm.world.state import ObjectState, WorldState, WorldStateError
from flexasm.world.store import ProductStore


def _pose(rng) -> np.ndarray:
    return se3.make_pose(se3.exp_so3(rng.normal(size=3)), rng.normal(scale=0.3, size=3))


def _world(rng) -> WorldState:
    w = WorldState()
    w.add("profile_1", "profile", _pose(rng), part="P1")
    w.add("profile_2", "profile", _pose(rng), part="P2")
    w.add("nut_1", "slot_nut", _pose(rng), cov=np.diag([1e-6] * 3 + [1e-4] * 3))
    return w


def test_a_joined_group_moves_as_one_body():
    rng = np.random.default_rng(3)
    w = _world(rng)
    w.join("profile_1", "nut_1")
    H_1N = np.linalg.inv(w.get("profile_1").H_WO) @ w.get("nut_1").H_WO
    H_2 = w.get("profile_2").H_WO.copy()
    w.set_pose("nut_1", _pose(rng))  # e.g. the estimator found the nut elsewhere
    np.testing.assert_allclose(np.linalg.inv(w.get("profile_1").H_WO) @ w.get("nut_1").H_WO, H_1N, atol=1e-12)
    np.testing.assert_array_equal(w.get("profile_2").H_WO, H_2)  # not in the group: untouched
    assert {o.id for o in w.group_members("profile_1")} == {"profile_1", "nut_1"}
    assert w.get("nut_1").state is ObjectState.JOINED and w.get("profile_2").state is ObjectState.IN_STORAGE
    with pytest.raises(WorldStateError, match="already in one group"):
        w.join("nut_1", "profile_1")


def test_critical_states_are_checked():
    w = _world(np.random.default_rng(4))
    w.grasp("profile_1")
    with pytest.raises(WorldStateError, match="holds 'profile_1' already"):
        w.grasp("profile_2")
    with pytest.raises(WorldStateError, match="not grasped"):
        w.release("profile_2", ObjectState.PLACED)
    w.release("profile_1", ObjectState.IN_FIXTURE, holder="fixture")
    assert w.grippers["gripper"] is None and w.get("profile_1").holder == "fixture"
    with pytest.raises(WorldStateError, match="not a rigid transform"):
        w.set_pose("profile_2", np.diag([2.0, 1, 1, 1]))
    with pytest.raises(WorldStateError, match="covariance"):
        w.set_pose("profile_2", np.eye(4), cov=-np.eye(6))
    with pytest.raises(WorldStateError, match="already mapped"):
        w.map_part("profile_2", "P1")
    assert w.by_part("P2").id == "profile_2"
    with pytest.raises(WorldStateError, match="not in the world state"):
        w.get("bracket_9")


def test_a_snapshot_restores_the_same_world():
    w = _world(np.random.default_rng(5))
    w.join("profile_1", "profile_2")
    w.grasp("nut_1")
    r = WorldState.from_snapshot(w.snapshot())
    assert r.grippers == w.grippers
    for k, o in w.objects.items():
        q = r.get(k)
        np.testing.assert_array_equal(q.H_WO, o.H_WO)
        np.testing.assert_array_equal(q.cov, o.cov)
        assert (q.state, q.part, q.holder, q.group) == (o.state, o.part, o.holder, o.group)


def test_the_store_keeps_products_plans_and_skills_across_processes(tmp_path):
    url = f"sqlite:///{tmp_path / 'db' / 'flexasm.db'}"
    store = ProductStore(url)
    store.add_product("s-shape", {"version": 1, "name": "s-shape"})
    with pytest.raises(ConfigError, match="stored already"):
        store.add_product("s-shape", {"version": 1, "name": "other"})
    plan_id = store.add_plan("s-shape", {"plan": [{"step": 1}]})
    again = ProductStore(url)  # a new process opens the same file
    assert again.products() == ["s-shape"] and again.latest_plan("s-shape") == (plan_id, {"plan": [{"step": 1}]})
    assert again.artefact_dir("s-shape", 1) == tmp_path / "db" / "artefacts" / "s-shape" / "1"
    with pytest.raises(ConfigError, match="not stored"):
        again.add_plan("t-shape", {})


def test_a_stopped_run_resumes_from_the_last_finished_skill(tmp_path):
    rng = np.random.default_rng(6)
    store = ProductStore(f"sqlite:///{tmp_path / 'flexasm.db'}")
    store.add_product("p", {"version": 1})
    run = store.start_run("p", None, mode="simulate")
    w = _world(rng)
    assert store.resume_point(run).world is None  # nothing done: start from the beginning
    a = store.skill_started(run, "1/place/PickAndPlace", "PickAndPlace", {"object": "profile_1"}, w)
    w.grasp("profile_1")
    w.release("profile_1", ObjectState.IN_FIXTURE, holder="fixture")
    store.skill_ended(a, "succeeded", "placed", w, {"recording": "runs/1/rec"})
    after_first = w.snapshot()
    b = store.skill_started(run, "2/insert/InsertPart", "InsertPart", {"object": "nut_1"}, w)
    w.grasp("nut_1")  # ... and the process stops here
    point = ProductStore(f"sqlite:///{tmp_path / 'flexasm.db'}").resume_point(run)
    assert point.done == ("1/place/PickAndPlace",) and point.interrupted == "2/insert/InsertPart"
    assert point.world.snapshot() == after_first  # the nut is not believed grasped
    assert store.skills(run)[0]["artefacts"] == {"recording": "runs/1/rec"}
    store.skill_ended(b, "succeeded", "in", w)
    with pytest.raises(ConfigError, match="ended already"):
        store.skill_ended(b, "failed", "", w)
    store.end_run(run, "succeeded")
    assert store.run_status(run) == "succeeded"


def test_a_bad_database_url_is_one_clear_error():
    with pytest.raises(ConfigError, match="--db"):
        ProductStore("nosuchdialect://x")


def test_a_file_that_is_no_database_or_is_locked_is_one_clear_error_and_is_kept(tmp_path):
    bad = tmp_path / "bad.db"
    junk = bytes(range(256)) * 12
    bad.write_bytes(junk)
    with pytest.raises(ConfigError, match="not a database"):
        ProductStore(f"sqlite:///{bad}")
    assert bad.read_bytes() == junk  # nothing written into it
    import sqlite3

    held = tmp_path / "held.db"
    other = sqlite3.connect(held, isolation_level=None)
    other.execute("CREATE TABLE t (x)")
    other.execute("BEGIN EXCLUSIVE")  # another process writing
    try:
        with pytest.raises(ConfigError, match="locked"):
            ProductStore(f"sqlite:///{held}?timeout=0.2")
    finally:
        other.execute("ROLLBACK")
        other.close()
