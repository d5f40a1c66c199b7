"""Tests of ar_overlay/: the AR session, the overlay image and the real parts."""
