"""dscvf-gcs: cooperative fixed-wing fleet guidance with the Distributed Safe Cooperative Vector Field."""

__version__ = "0.1.0"
