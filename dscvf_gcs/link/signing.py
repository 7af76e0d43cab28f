"""MAVLink 2 message signing for the link layer, under the link layer's names: the key file, and a pymavlink MAVLink
object set up to sign and to check. The functions live in dscvf_gcs.protocol (the SITL rig uses them too), whose
docstring describes the signing, the key file and RADIO_STATUS, the one message accepted unsigned.
"""
from __future__ import annotations

from dscvf_gcs.protocol import MSG_ID_RADIO_STATUS, UNSIGNED_ALLOWED, SigningKeyError
from dscvf_gcs.protocol import SIGNING_EPOCH_S as EPOCH_2015_S
from dscvf_gcs.protocol import SIGNING_KEY_BYTES as KEY_BYTES
from dscvf_gcs.protocol import apply_signing as apply
from dscvf_gcs.protocol import load_signing_key as load_key
from dscvf_gcs.protocol import signing_timestamp_now as timestamp_now

__all__ = ["EPOCH_2015_S", "KEY_BYTES", "MSG_ID_RADIO_STATUS", "SigningKeyError", "UNSIGNED_ALLOWED", "apply",
           "load_key", "timestamp_now"]
