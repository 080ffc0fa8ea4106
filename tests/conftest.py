import signal

import pytest
import torch

# The Ctrl-C tests send real SIGINTs to meteornet processes they start. A suite started as a
# background job of a non-interactive shell (`.ci/run &`, nohup) inherits SIGINT ignored, and an
# ignored signal stays ignored in every child: Python would then install no KeyboardInterrupt
# handler there and the signal would do nothing. A handler here (not SIG_IGN) is reset to the
# default in each child at exec, as in a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def backends_for(device: str) -> list[str]:
    return ["numba", "torch"] if device == "cpu" else ["torch"]


# every (device, backend) pair the machine can run; CUDA cases run only where present
DEVICE_BACKENDS = [(d, b) for d in DEVICES for b in backends_for(d)]


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(1234)
