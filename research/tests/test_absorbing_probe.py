"""research/absorbing_probe.py reads the zoo's policy_kwargs strings as literals, never running them."""

from __future__ import annotations

import pytest

from research.absorbing_probe import literal_kwargs


def test_literal_kwargs_reads_the_zoo_form_and_refuses_code() -> None:
    assert literal_kwargs("dict(net_arch=[64, 64])") == {"net_arch": [64, 64]}
    assert literal_kwargs("{'net_arch': [8], 'state_dependent_std': True}") == {"net_arch": [8], "state_dependent_std": True}
    for code in ("__import__('os').system('true')", "dict(net_arch=list(range(3)))", "dict(**x)", "[64, 64]"):
        with pytest.raises(ValueError):
            literal_kwargs(code)
