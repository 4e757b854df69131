"""schemathesis hooks for .ci/schemathesis.sh (loaded through SCHEMATHESIS_HOOKS).

One hook, one narrowing, for one known class of multipart false positives (schemathesis#3777
/ #3801). A multipart/form-data part is text on the wire. When a negative mutation changes
the JSON-Schema `type` of an optional *string* field of a multipart body, what is sent is
either
- *no part at all*, for an empty array (a valid request without that field, e.g. an image
  with no depth: seen on /v1/detect's `depth` and `params`), or
- one text part, for an object, number, boolean or null (`{}` is sent as the text "{}"),
which is a string like any other. The server cannot see such a violation, so accepting the
request is right, and negative_data_rejection's ST201 is a false positive.

`filter_failure` drops an ST201 only when *every* mutation schemathesis recorded for the case
is of that kind: a `type` change at a top-level property whose original type includes
"string", on a multipart body that holds `[]` or a non-array value there. Anything else (JSON
bodies, arrays of one or more values, `format`, `pattern`, range or `required` mutations, a
case whose metadata is missing or shaped differently than the pinned version writes it) keeps
the failure, so a real acceptance of invalid data still fails CI. Each kind of dropped failure
is printed to stderr once.
"""

import sys

import schemathesis
from schemathesis.core.failures import AcceptedNegativeData

_REPORTED = set()


def _mutations(case):
    meta = getattr(case, "_meta", None)
    phase = getattr(meta, "phase", None)
    data = getattr(phase, "data", None)
    return tuple(getattr(data, "mutations", ()) or ())


def _unseen_on_the_wire(mutation, body):
    path = tuple(getattr(mutation, "path", ()) or ())
    if len(path) != 1 or not isinstance(path[0], str) or path[0] not in body:
        return False
    if str(getattr(mutation, "operator", "")) != "change_type":
        return False
    if tuple(getattr(mutation, "keywords", ()) or ()) != ("type",):
        return False
    # The pinned version writes the original type as e.g. "null | string".
    original = str(getattr(mutation, "original_value", "") or "")
    if "string" not in (t.strip() for t in original.split("|")):
        return False
    value = body[path[0]]
    return value == [] or not isinstance(value, list)


@schemathesis.hook
def filter_failure(ctx, failure, case, response):
    if not isinstance(failure, AcceptedNegativeData):
        return True
    if not (case.media_type or "").startswith("multipart/form-data"):
        return True
    body = case.body
    if not isinstance(body, dict):
        return True
    mutations = _mutations(case)
    if not mutations or not all(_unseen_on_the_wire(m, body) for m in mutations):
        return True
    fields = ", ".join(sorted(m.path[0] for m in mutations))
    seen = (case.operation.label, fields)
    if seen not in _REPORTED:  # shrinking calls the hook again for the same case
        _REPORTED.add(seen)
        print(
            f"schemathesis_hooks: dropped an {failure.code} on {case.operation.label}: a `type` "
            f"change of the multipart string field(s) {fields} is not visible on the wire",
            file=sys.stderr,
        )
    return False
