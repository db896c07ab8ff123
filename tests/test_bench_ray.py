"""benchmarks/bench_ray.py's peer for RayVecEnv, SubprocVecEnv with several envs per process: the same envs as a
DummyVecEnv, step for step, with every call reaching the env asked."""

import cloudpickle
import numpy as np
from helpers import assert_steps_as

from benchmarks import bench_ray

# the worker processes unpickle GroupedEnvs: by value, since they cannot import benchmarks/
cloudpickle.register_pickle_by_value(bench_ray)


def test_grouped_subproc_vec_env_steps_resets_and_routes_calls_as_a_dummy_vec_env():
    grouped, dummy = bench_ray.GroupedSubprocVecEnv(4, envs_per_process=2), bench_ray.make("dummy", 4, 1)
    try:
        assert grouped.num_envs == 4 and len(grouped.processes.processes) == 2
        assert grouped.observation_space == dummy.observation_space and grouped.action_space == dummy.action_space
        grouped.seed(3)
        dummy.seed(3)
        np.testing.assert_array_equal(grouped.reset(), dummy.reset())
        assert [info["distance"] for info in grouped.reset_infos] == [info["distance"] for info in dummy.reset_infos]
        assert assert_steps_as(grouped, dummy, steps=120) >= 4  # episodes ended and reset inside the processes
        for venv in (grouped, dummy):
            venv.set_attr("marker", "a")
            venv.set_attr("marker", "b", indices=[1, 2])
        assert grouped.get_attr("marker", indices=[2, 0, 1]) == ["b", "a", "b"]  # the order asked, across processes
        assert grouped.get_attr("trigger") == dummy.get_attr("trigger")
        assert grouped.env_method("request_help", "test", priority=2.0, indices=[3]) == [True]
        assert dummy.env_method("request_help", "test", priority=2.0, indices=[3]) == [True]
        infos, expected = grouped.step(np.zeros((4, 7), np.float32))[3], dummy.step(np.zeros((4, 7), np.float32))[3]
        assert [bool(info.get("help_requested")) for info in infos] == [False, False, False, True]
        assert [info.get("paused") for info in infos] == [info.get("paused") for info in expected]
    finally:
        grouped.close()
        dummy.close()
