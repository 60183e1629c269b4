"""The bus contract: DBC loading, per-message encode/decode, AUTOSAR E2E Profile 1 protection."""

from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.e2e import E2EReceiver, E2ESender, E2EState, E2EStatus, crc8_sae_j1850, p1_crc
from canhil.codec.messages import Contract, CtrlStatus, MessageCodec, build_codecs, sample_time_ms

__all__ = [
    "Contract",
    "CtrlStatus",
    "E2EReceiver",
    "E2ESender",
    "E2EState",
    "E2EStatus",
    "MessageCodec",
    "build_codecs",
    "crc8_sae_j1850",
    "default_dbc_path",
    "load_database",
    "p1_crc",
    "sample_time_ms",
]
