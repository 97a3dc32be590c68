"""The operator console: `gpn-hil console` serves a live 3-D view of the stack and its controls.

`gpn_hil.console.app.Console` is the page (subscriptions, buttons, the view thread);
`gpn_hil.console.scene.ConsoleScene` is what it draws; `python -m gpn_hil.console` runs it as a
process (what `gpn-hil console` and `gpn-hil up --console` start); `gpn_hil.console.headless`
points headless Chromium at it (tests, benchmark, screenshot). Nothing is imported here, so the
CLI can read the console's arguments without loading viser and the robot's meshes.
"""
