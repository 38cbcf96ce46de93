"""DemoDICE policy: the shared actor plus the state value nu(s) and the discriminator c(s, a)."""

from sb3_demodice.common.policies import Discriminator, OfflinePolicy, StateValue


class DemoDICEPolicy(OfflinePolicy):
    """Actor pi(a|s), nu(s) and c(s, a) (``net_arch`` list for all three, or dict with keys ``pi``, ``nu``, ``disc``).

    The actor's log-std is one state-independent vector by default (``state_dependent_std=False``): with NLL
    training a std head lets hard states stop pulling the mean (docs/design.md).
    """

    net_keys = ("pi", "nu", "disc")
    nu: StateValue
    discriminator: Discriminator

    def _build_extra(self) -> None:
        self.nu = StateValue(self.net_obs_dim, self.net_arch["nu"], self.activation_fn)
        self.discriminator = Discriminator(self.net_obs_dim, self.action_dim, self.net_arch["disc"], self.activation_fn)


MlpPolicy = DemoDICEPolicy
