"""Reading the YAML files of rl-zoo run folders without running code from them.

rl_zoo3 writes ``config.yml`` and ``args.yml`` with ``yaml.dump`` of an ``OrderedDict``, which tags the file
``!!python/object/apply:collections.OrderedDict``, and reads them back with ``yaml.UnsafeLoader``: any other
``!!python/...`` tag in a shared result folder would run. :class:`ZooLoader` is ``yaml.SafeLoader`` plus that one
tag, built as a plain dict.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from sb3_demodice.data.transitions import DataError

ORDERED_DICT_TAG = "tag:yaml.org,2002:python/object/apply:collections.OrderedDict"


class ZooLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads rl_zoo3's ``OrderedDict`` tag (a list of key-value pairs) as a dict."""


def _ordered_dict(loader: ZooLoader, node: yaml.Node) -> dict[Any, Any]:
    """``!!python/object/apply:collections.OrderedDict [[[key, value], ...]]`` -> ``{key: value, ...}``."""
    args = loader.construct_sequence(node, deep=True) if isinstance(node, yaml.SequenceNode) else None
    if not args or not all(isinstance(pair, list) and len(pair) == 2 for pair in args[0]):
        message = "an OrderedDict needs one list of [key, value] pairs"
        raise yaml.constructor.ConstructorError(None, None, message, node.start_mark)
    return dict(args[0])


ZooLoader.add_constructor(ORDERED_DICT_TAG, _ordered_dict)


def load_zoo_yaml(path: str | Path) -> Any:
    """The content of one rl-zoo YAML file (``config.yml``, ``args.yml``), read safely.

    :raises DataError: naming the file, when it holds a tag other than rl_zoo3's ``OrderedDict`` (code, objects)
    """
    try:
        return yaml.load(Path(path).read_text(), Loader=ZooLoader)  # ZooLoader: SafeLoader plus one tag
    except yaml.constructor.ConstructorError as err:
        raise DataError(
            f"{path} holds a YAML tag that would build a Python object ({err.problem}): it was not written by rl_zoo3 and "
            "is not read. Delete the file or the run folder if you did not write it."
        ) from None
    except yaml.YAMLError as err:
        raise DataError(f"{path} is not valid YAML ({err}): repair or delete it.") from None
