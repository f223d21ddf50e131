"""Versioned artifact workspace (the contract between stages).

Layout: ``<workspace>/<stage>/<version>/manifest.json`` + payload files, where ``version`` is
``v001``, ``v002``, ... Stages meet only through artifacts on disk.

API used by every stage (``stages/*.py``)::

    ws = Workspace(Path("runs/lego"))
    dataset = ws.resolve_input("dataset", spec=None)        # latest current, or "dataset/v002"
    with ws.open_run("visibility", params={...}, inputs={"dataset": dataset, "surface": surf},
                     force=False) as run:
        if run.cached is not None:        # same params + same input digests: cache hit
            return run.cached
        out = run.dir                     # temp folder inside the workspace; write payload here
        ... write files under out ...
        run.metrics.update({"rays_per_s": 1.2e7})
        with run.timer("trace"):          # timings[name] = seconds
            ...
    art = run.artifact                    # the committed Artifact (atomic rename on exit)

On an exception inside the ``with`` block the temp folder is removed and nothing is committed.
A lock file ``<workspace>/<stage>/.lock`` (holding pid + host + start time) keeps a second run
of the same stage out with a one-line ``WorkspaceError``; a lock whose pid is dead is stale and
is taken over.
"""
