"""Ground-truth synthetic datasets rendered with Mitsuba 3 (``ltrace synth``, ``builtin:NAME``)."""
