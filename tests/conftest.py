import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def backends_for(device: str) -> list[str]:
    return ["numba", "torch"] if device == "cpu" else ["torch"]


# every (device, backend) pair the machine can run; CUDA cases run only where present
DEVICE_BACKENDS = [(d, b) for d in DEVICES for b in backends_for(d)]


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(1234)
