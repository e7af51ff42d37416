"""Hydra search-path plugin: adds the config directories RoboICL plugins contribute.

Hydra discovers this module through the ``hydra_plugins`` namespace package; it asks RoboICL's
plugin manager (the ``roboicl_config_searchpath`` hook) which directories to add, and puts every
registered factory's group option into Hydra's ConfigStore (``roboicl_core.config_nodes``), so
``embodiment=myrobot`` resolves from the plugin's registration alone.
"""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.plugins import Plugins
from hydra.plugins.search_path_plugin import SearchPathPlugin


class RoboICLSearchPathPlugin(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        from roboicl_core.config_nodes import store_nodes
        from roboicl_core.plugins import config_searchpaths, registry

        for path in config_searchpaths():
            search_path.append(provider="roboicl-plugin", path=path)
        # Each registered factory's group option, made from its signature (Hydra composes after this).
        store_nodes(registry())


def register() -> None:
    """Register the plugin explicitly (idempotent).

    Hydra finds it by scanning the ``hydra_plugins`` namespace, which works for regular installs
    but not through setuptools' editable-install finder; ``python -m roboicl_core`` and code that
    uses Hydra's compose API call this so both kinds of install behave the same.
    """
    Plugins.instance().register(RoboICLSearchPathPlugin)
