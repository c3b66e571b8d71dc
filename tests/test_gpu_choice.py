"""Which GPU a rank takes (pydem.decomposition.gpu_choice): no GPU needed, the choice is a function of
the environment, the GPU count and the rank."""
import pytest

from pydem.decomposition.gpu_choice import LOCAL_RANK_VARS, choose_gpu
from pydem.errors import ConfigError


@pytest.mark.parametrize("var", LOCAL_RANK_VARS)
def test_each_launchers_local_rank_picks_the_gpu(var):
    assert choose_gpu({var: "3"}, 4, rank=0) == (3, f"{var}=3")
    assert choose_gpu({var: "5"}, 4, rank=0) == (1, f"{var}=5, mod 4 GPUs")


def test_the_first_variable_in_order_wins():
    env = {"SLURM_LOCALID": "1", "OMPI_COMM_WORLD_LOCAL_RANK": "2", "PMI_LOCAL_RANK": "3"}
    assert choose_gpu(env, 4, rank=0) == (1, "SLURM_LOCALID=1")
    env.pop("SLURM_LOCALID")
    assert choose_gpu(env, 4, rank=0) == (2, "OMPI_COMM_WORLD_LOCAL_RANK=2")
    assert choose_gpu({"SLURM_LOCALID": "", "MPI_LOCALRANKID": "2"}, 4, rank=0)[0] == 2   # empty: not set


def test_without_a_launcher_variable_ranks_go_round_robin():
    for rank, want in ((0, 0), (1, 1), (2, 0), (5, 1)):
        device, why = choose_gpu({"SLURM_PROCID": "9"}, 2, rank)
        assert device == want and "round robin" in why and f"rank {rank} on this node mod 2 GPUs" in why


def test_one_visible_gpu_is_taken_whatever_the_local_rank():
    assert choose_gpu({"SLURM_LOCALID": "3", "CUDA_VISIBLE_DEVICES": "5"}, 1, rank=3) == \
        (0, "CUDA_VISIBLE_DEVICES=5 leaves one GPU visible")
    assert choose_gpu({}, 1, rank=2) == (0, "the only GPU visible")


def test_bad_input_is_one_line_naming_the_variable():
    with pytest.raises(ConfigError, match=r"^SLURM_LOCALID = 'x1': must be a whole number >= 0"):
        choose_gpu({"SLURM_LOCALID": "x1"}, 2, rank=0)
    with pytest.raises(ConfigError, match="^CUDA_VISIBLE_DEVICES = '': leaves no GPU visible"):
        choose_gpu({"CUDA_VISIBLE_DEVICES": ""}, 0, rank=0)


def test_an_mpi_rank_follows_its_launcher_and_the_log_says_so(monkeypatch, capsys):
    """device_for (the CUDA subdomain's placement) hands the environment to choose_gpu for an MPI rank,
    and not for subdomains of one process (which spread over its GPUs), and logs the choice."""
    import sys
    import types
    from pydem.decomposition.cuda_subdomain import device_for
    runtime = types.SimpleNamespace(getDeviceCount=lambda: 4, deviceCanAccessPeer=lambda a, b: int(b != 3))
    monkeypatch.setitem(sys.modules, "cupy", types.SimpleNamespace(cuda=types.SimpleNamespace(runtime=runtime)))
    monkeypatch.setenv("SLURM_LOCALID", "2")
    mpi_rank = types.SimpleNamespace(size=8, ranks=[5], node_rank=lambda r: 1,
                                     describe_buffers=lambda: "packs staged through host memory (asked)")
    assert device_for(5, mpi_rank) == 2
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("pydem: rank 5 on ") and \
        line.endswith(": GPU 2 of 4 (SLURM_LOCALID=2); packs staged through host memory (asked)"), line
    one_process = types.SimpleNamespace(size=3, ranks=[0, 1, 2], node_rank=lambda r: r,
                                        describe_buffers=lambda: "packs handed over in this process")
    assert [device_for(r, one_process) for r in range(3)] == [0, 1, 2]
    last = capsys.readouterr().out.splitlines()[-1]
    assert "GPU 2 of 4 (no launcher local-rank variable" in last, last
    # (GPUs of one process: its peers, and the GPU this stand-in runtime gives no peer access to)
    assert last.endswith("; peer to peer with GPUs [0, 1], through host memory from GPUs [3]"), last


def test_a_one_process_gpu_run_says_which_gpu(monkeypatch, capsys):
    """`pydem run` on one process (a Simulation) prints the GPU it steps on and why (the CPU stand-in of
    CuPy, two devices, the second current)."""
    import sys
    import warnings
    import fake_cupy
    from pydem.decomposition import launch
    from pydem.scene_file import load_builtin
    mods = fake_cupy._modules()
    for k, v in mods.items():
        monkeypatch.setitem(sys.modules, k, v)
    monkeypatch.setattr(fake_cupy, "DEVICES", 2)
    monkeypatch.setattr(fake_cupy, "_current", [1])
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "2,3")
    assert launch.current_gpu() == "GPU 1 of 2 (CPU emulation (tests/fake_cupy.py); CUDA_VISIBLE_DEVICES=2,3)"
    monkeypatch.setattr(launch, "launched_ranks", lambda: 1)

    class FakeSim:                     # (the line, not a run: the scene's stepping is other tests' business)
        backend_name = "cuda"

        def __init__(self, *a, **k):
            pass
    import pydem.simulation
    monkeypatch.setattr(pydem.simulation, "Simulation", FakeSim)
    scene, spec = load_builtin("settle")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        launch.make_driver(scene, spec, "cuda")
    assert "GPU 1 of 2 (CPU emulation" in capsys.readouterr().out
