"""Reads a run.mcap with Foxglove's own `mcap` reader (PyPI), an independent implementation, and
validates every message against the JSON Schema its channel carries (`jsonschema`, draft 2020-12).
Prints one line per topic; exits 1 if any message does not validate or the file does not read.
"""
import json
import sys
from collections import Counter

import jsonschema
from mcap.reader import make_reader


def main(path):
    counts, bad = Counter(), []
    validators = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            print("no summary section", file=sys.stderr)
            return 1
        for schema, channel, message in reader.iter_messages():
            if schema is None or schema.encoding != "jsonschema" or channel.message_encoding != "json":
                bad.append(f"{channel.topic}: schema/encoding {schema and schema.encoding}/{channel.message_encoding}")
                continue
            v = validators.get(schema.id)
            if v is None:
                s = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(s)
                v = validators[schema.id] = jsonschema.Draft202012Validator(s)
            msg = json.loads(message.data)
            errors = list(v.iter_errors(msg))
            if errors:
                bad.append(f"{channel.topic} seq {message.sequence}: {errors[0].message}")
            counts[(channel.topic, schema.name)] += 1
    for (topic, name), n in sorted(counts.items()):
        print(f"{topic} [{name}] {n}")
    print(f"channels {len(summary.channels)} schemas {len(summary.schemas)} messages {sum(counts.values())}")
    for b in bad[:10]:
        print("INVALID", b)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
