"""schemathesis hooks of tests/integration/schemathesis.rs: two rules of usip's that OpenAPI 3.0
cannot state, applied to the generated requests so that their bodies get read.

- A deadline (`x-request-timeout-ms`) shorter than the work takes on this machine is refused
  at once, before the body is read (504 deadline_too_short), and schemathesis draws that header
  from 1 ms up: nearly every case would test that one refusal. A generated deadline under
  FLOOR_MS is raised to FLOOR_MS; values the header's schema refuses (0, negatives, fractions,
  words, past u64) go as generated, for the server to refuse with 400. deadline_too_short has
  its own tests (src/serve/tests/errors.rs).
- The query options of POST /v1/detect are for binary bodies; a JSON body carries its options
  inside, and a query beside it is refused (400; tests/integration/formats.rs). OpenAPI 3.0 has
  parameters per operation, not per media type, so a JSON case drops its query.
"""

import schemathesis

DEADLINE_HEADER = "x-request-timeout-ms"
FLOOR_MS = 10_000
JSON_BODIES = ("application/json", "application/vnd.ros.pointcloud2+json")


@schemathesis.hook
def before_call(context, case, kwargs):
    headers = case.headers or {}
    for name, value in list(headers.items()):
        text = str(value).strip()
        if name.lower() == DEADLINE_HEADER and text.isdigit() and 1 <= int(text) < FLOOR_MS:
            headers[name] = str(FLOOR_MS)
    if case.path == "/v1/detect" and case.media_type in JSON_BODIES and case.query:
        case.query = {}
