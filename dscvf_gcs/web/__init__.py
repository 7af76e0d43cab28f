"""The web map: a live flight or a run folder on one page (server.py), the loop's snapshot (live.py, snapshot.py),
the replay of a run folder (replay.py), the page itself (static/). Needs the `web` extra (aiohttp)."""
