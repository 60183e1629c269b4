"""Secured onboard communication: AUTOSAR SecOC authenticators, freshness values and keys from a key file."""
