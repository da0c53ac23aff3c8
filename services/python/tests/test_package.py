"""The package itself: the kit under test is the installed one (not the
source folder beside these tests), its version names the bus contract it
speaks, its public names are where users reach for them, and
``python -m aic_plant`` runs."""

from __future__ import annotations

import subprocess
import sys
import unittest
from importlib import metadata
from pathlib import Path

import aic_plant

SOURCE = Path(__file__).resolve().parents[1]


class Package(unittest.TestCase):
    def test_the_kit_under_test_is_the_installed_package(self) -> None:
        imported = Path(aic_plant.__file__).resolve()
        self.assertFalse(
            imported.is_relative_to(SOURCE),
            f"aic_plant was imported from the source tree ({imported}): "
            "pip install ./services/python (not -e) and run pytest outside services/python",
        )
        installed = Path(str(metadata.distribution("aic-plant").locate_file("aic_plant/__init__.py"))).resolve()
        self.assertEqual(imported, installed)

    def test_the_version_names_the_bus_contract(self) -> None:
        self.assertEqual(aic_plant.__version__, metadata.version("aic-plant"))
        self.assertEqual((aic_plant.CONTRACT_VERSION, aic_plant.VERSION), (1, 1))
        self.assertTrue(aic_plant.__version__.endswith(f"+contract.{aic_plant.CONTRACT_VERSION}"), aic_plant.__version__)
        self.assertEqual(aic_plant.decode(aic_plant.encode({}))["v"], aic_plant.CONTRACT_VERSION)
        self.assertIn("eclipse-zenoh==1.10.0", metadata.requires("aic-plant") or [])

    def test_the_public_names_are_the_packages(self) -> None:
        for name in aic_plant.__all__:
            self.assertTrue(hasattr(aic_plant, name), name)
        for name in [
            "stream", "Model", "PlantService", "sin", "constant", "argument_parser", "open_session", "ChaCha8",
            "Link", "LinkSpec", "resolve", "plan_of_request", "simo_example", "main", "serve", "MAX_STEPS",
        ]:
            self.assertIn(name, aic_plant.__all__)

    def test_python_m_aic_plant_serves_the_simo_example(self) -> None:
        out = subprocess.run(
            [sys.executable, "-m", "aic_plant", "--help"], capture_output=True, text=True, timeout=60, cwd="/"
        )
        self.assertEqual(out.returncode, 0, out.stderr)
        for flag in ("--connect", "--listen", "--prefix", "--id", "--capacity", "--command-timeout-ms"):
            self.assertIn(flag, out.stdout)
