"""Hydra search-path plugin: adds the config directories RoboICL plugins contribute.

Hydra discovers this module through the ``hydra_plugins`` namespace package; it asks RoboICL's
plugin manager (the ``roboicl_config_searchpath`` hook) which directories to add, so a third-party
package can ship ``embodiment/myrobot.yaml`` without editing the core.
"""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin


class RoboICLSearchPathPlugin(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        from roboicl_core.plugins import config_searchpaths

        for path in config_searchpaths():
            search_path.append(provider="roboicl-plugin", path=path)
