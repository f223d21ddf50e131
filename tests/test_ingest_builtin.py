"""builtin:NAME?options parsing (the synthesis itself is tested in test_synth_*)."""

import pytest

from ltcli.errors import LtraceError
from stages.ingest import parse_builtin


def test_query_options_are_typed():
    name, opts = parse_builtin("builtin:thin?views=12&res=48&direct_only=true&test_probes=/p")
    assert name == "thin" and opts == {"views": 12, "res": 48, "direct_only": True, "test_probes": "/p"}
    assert parse_builtin("builtin:glossy") == ("glossy", {})


@pytest.mark.parametrize("bad,msg", [("builtin:blocks?colour=1", "unknown builtin option 'colour'"),
                                     ("builtin:blocks?res=big", "option res must be an integer")])
def test_bad_options_are_one_line_errors(bad, msg):
    with pytest.raises(LtraceError, match=msg):
        parse_builtin(bad)
