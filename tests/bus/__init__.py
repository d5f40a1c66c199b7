"""Tests of bus/: messages, codecs, recordings and the zenoh bus."""
