"""The envs this package registers with Gymnasium (at ``import sb3_bcql``): MiniGrid's tasks with image
observations.

MiniGrid's observations are a Dict (an egocentric 7x7 image, the direction, the mission text); the offline
algorithms take Box observations. For a task whose mission never changes the image is what matters, so
``sb3_bcql/<task>-Image-v<k>`` is MiniGrid's ``<task>-v<k>`` with its image alone (:class:`ImageObservation`, as
minigrid's ``ImgObsWrapper``: ``Box(0, 255, (7, 7, 3), uint8)``, which SB3's networks scale by 1/255). Datasets
record this id, so their env is made again from the registry (minigrid itself is imported only then: ``pip install
minigrid``). The tasks of :data:`MINIGRID_TASKS` are registered at import; any other MiniGrid or BabyAI task's image
env is registered when a dataset that records it is opened (:func:`register_image_env`).
"""

from __future__ import annotations

import re
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec

from sb3_bcql.common.data import ENV_REGISTRARS

#: MiniGrid tasks with a fixed mission, registered with image observations
MINIGRID_TASKS = (
    "BabyAI-GoToRedBallGrey-v0",
    "BabyAI-GoToRedBall-v0",
    "BabyAI-OpenRedDoor-v0",
    "MiniGrid-Empty-8x8-v0",
    "MiniGrid-DoorKey-5x5-v0",
)


#: the prefixes of MiniGrid's and BabyAI's env ids, the only ones whose image envs are registered on demand
MINIGRID_PREFIXES = ("MiniGrid-", "BabyAI-")


def image_env_id(env_id: str) -> str:
    """``"BabyAI-GoToRedBall-v0"`` → ``"sb3_bcql/BabyAI-GoToRedBall-Image-v0"``."""
    match = re.fullmatch(r"(.+)-v(\d+)", env_id)
    if match is None:
        raise ValueError(f"{env_id!r} is not a versioned Gymnasium id (NAME-vN).")
    return f"sb3_bcql/{match[1]}-Image-v{match[2]}"


def make_minigrid(env_id: str, **kwargs: Any) -> gym.Env:
    """MiniGrid's env ``env_id`` itself (its time limit is its own ``max_steps``); the image wrapper is the
    registered spec's extra wrapper, so a dataset's recorded spec matches the registry's."""
    try:
        import minigrid  # noqa: F401 - registers MiniGrid's envs
    except ImportError as error:
        raise gym.error.DependencyNotInstalled(
            f"{env_id} is a MiniGrid env: install minigrid (pip install minigrid) to make it."
        ) from error
    return gym.make(env_id, **kwargs).unwrapped


class ImageObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """A MiniGrid env's image observation alone (as minigrid's ``ImgObsWrapper``; this one records its
    constructor, so that Gymnasium can make it again from a spec)."""

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Dict), "MiniGrid's observations are a Dict"
        self.observation_space = space["image"]

    def observation(self, observation: dict) -> Any:
        return observation["image"]


#: the image wrapper, applied by ``gym.make`` after the env
IMAGE_WRAPPER = WrapperSpec("ImageObservation", "sb3_bcql.envs:ImageObservation", {})


def register_image_env(task: str) -> str:
    """Register ``sb3_bcql/<task>-Image-v<k>`` for the MiniGrid or BabyAI env ``task`` (once); its id.

    :raises ValueError: ``task`` is no MiniGrid or BabyAI id
    """
    if not task.startswith(MINIGRID_PREFIXES):
        raise ValueError(f"{task!r} is no MiniGrid or BabyAI env id (MiniGrid-* or BabyAI-*).")
    env_id = image_env_id(task)
    if env_id not in gym.registry:
        gym.register(
            env_id, entry_point="sb3_bcql.envs:make_minigrid", kwargs={"env_id": task},
            additional_wrappers=(IMAGE_WRAPPER,),
        )  # fmt: skip
    return env_id


def task_of_image_env(env_id: str) -> str | None:
    """The MiniGrid or BabyAI task of an image env id (``"sb3_bcql/BabyAI-GoToRedBall-Image-v0"`` →
    ``"BabyAI-GoToRedBall-v0"``), ``None`` for any other id."""
    match = re.fullmatch(r"sb3_bcql/(.+)-Image-v(\d+)", env_id)
    task = None if match is None else f"{match[1]}-v{match[2]}"
    return task if task is not None and task.startswith(MINIGRID_PREFIXES) else None


def register_named_image_env(env_id: str) -> None:
    """Register ``env_id`` where it is the image env of a MiniGrid or BabyAI task (:func:`task_of_image_env`): the
    data layer calls it with the env id a dataset records (``ENV_REGISTRARS``)."""
    task = task_of_image_env(env_id)
    if task is not None:
        register_image_env(task)


def register_envs() -> None:
    """Register ``sb3_bcql/<task>-Image-v<k>`` for each of :data:`MINIGRID_TASKS` (once)."""
    for task in MINIGRID_TASKS:
        register_image_env(task)


register_envs()
ENV_REGISTRARS.append(register_named_image_env)
