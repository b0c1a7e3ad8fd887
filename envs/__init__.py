"""The world: the digital human, its rifle, the ground, contact mechanics and the tasks.

Importing this package registers the Gymnasium environments of :data:`ENVIRONMENTS`
(``gym.make("predyn/Aim-v0")``...); the environment modules themselves load on ``gym.make``.
"""

from gymnasium.envs.registration import register, registry

from predyn.envs.env_config import DEFAULT_CONTROL_FREQUENCY_HZ, episode_steps
from predyn.envs.tasks import AIM, KNEEL, PRONE

ENVIRONMENTS = (
    ("predyn/Aim-v0", "predyn.envs.aim_env:AimEnv", AIM),
    ("predyn/Kneel-v0", "predyn.envs.kneel_env:KneelEnv", KNEEL),
    ("predyn/Prone-v0", "predyn.envs.prone_env:ProneEnv", PRONE),
)
"""Environment id, entry point and task of every registered environment."""

for _env_id, _entry_point, _task in ENVIRONMENTS:
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point=_entry_point,
            max_episode_steps=episode_steps(_task, DEFAULT_CONTROL_FREQUENCY_HZ),
        )
