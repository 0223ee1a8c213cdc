//! socketcand.
