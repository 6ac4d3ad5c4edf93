"""Constants shared by tests/serving's conftest and test files.

A module of its own name: ``from conftest import ...`` in a test file resolves to whichever folder's
conftest was imported first when several test folders are collected in one run."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
IMAGE_SIZE = 32  # smaller frames than the tiny preset's 64: every CPU step stays in milliseconds
