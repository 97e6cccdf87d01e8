"""Reading an MCAP recording back in tests: the mcap reader with the protobuf decoder (the
Foxglove schemas) and a JSON one (the view's own status channel)."""

from __future__ import annotations

import json

from mcap.decoder import DecoderFactory as _Factory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory


class JsonDecoderFactory(_Factory):
    """Decodes the messages of JSON channels."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def read_mcap(path) -> tuple[dict[str, str], dict[str, list]]:
    """({topic: schema name}, {topic: [(log time ns, decoded message), ...]}) of an MCAP file."""
    factories = [ProtobufDecoderFactory(), JsonDecoderFactory()]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        channels = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        f.seek(0)
        msgs: dict[str, list] = {}
        for _schema, ch, msg, decoded in make_reader(f, decoder_factories=factories).iter_decoded_messages():
            msgs.setdefault(ch.topic, []).append((msg.log_time, decoded))
    return channels, msgs
