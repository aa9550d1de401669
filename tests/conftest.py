import os

os.environ.setdefault("WANDB_MODE", "disabled")

# Under pytest-xdist (``make test`` runs one worker per core) each worker, and each process a test
# starts, uses one thread: torch's default of one thread per core in every worker oversubscribes
# the cores, and its parallel kernels then run several times slower than on one thread.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
