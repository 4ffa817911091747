"""Session set-up: register the Myosolid USD schema before any test touches a USD stage.

USD builds its schema registry once per process; tests that need a runtime
without the plugin run in subprocesses.
"""

import myosolid

myosolid.usd_register()
