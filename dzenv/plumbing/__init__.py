"""The project's plumbing, on the ground floor so that every package above may use it:
declared parameters (``params``), files written atomically and JSON (``files``), and the
entry-point plugin registry with its one error (``plugins``). Nothing here knows DisasterZone."""
