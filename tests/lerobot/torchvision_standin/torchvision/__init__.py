"""An import-only stand-in for torchvision in the lerobot-dataset venv (make lerobot-venv).

lerobot-dataset 0.4.4 imports torchvision at module level (``datasets/utils.py``: ``transforms``,
whose ``ToTensor`` converts *image* features; ``datasets/video_utils.py``: its pyav backend's
``torchvision.io.VideoReader``), although its package lists no torchvision, and no torchvision
wheel on PyPI imports beside a CPU torch (they are CUDA builds: ``_C.so`` needs
``libc10_cuda.so``). Our datasets hold video features only, which lerobot-dataset decodes with
torchcodec (its default backend where torchcodec is installed), so neither use is reached; this
package makes the import succeed and fails loudly if either is ever called. load_dataset.py puts
it on the path only where no torchvision is installed."""

__version__ = "0.0.0+standin"


def set_video_backend(backend):
    raise RuntimeError("torchvision stand-in: the pyav backend's decoding is not available here "
                       "(tests/lerobot/torchvision_standin); decode with torchcodec")


class _IO:
    def __getattr__(self, name):
        raise RuntimeError(f"torchvision stand-in: torchvision.io.{name} is not available here")


io = _IO()

from torchvision import transforms  # noqa: E402,F401
