"""forestdata: multimodal episode datasets and a dynamics model zoo for off-road robots."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("forestdata")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0"

__all__ = ["__version__", "load_episodes"]


def __getattr__(name: str):
    # Lazy: importing forestdata must not import lerobot/torch.
    if name == "load_episodes":
        from forestdata.loader import load_episodes

        return load_episodes
    raise AttributeError(name)
