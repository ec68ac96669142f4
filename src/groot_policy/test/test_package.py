"""groot_policy installs as one consistent package (version in package.xml, setup.py metadata and module)."""

import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

import groot_policy


def test_versions_agree():
    package_xml = Path(__file__).resolve().parents[1] / "package.xml"
    assert ET.parse(package_xml).getroot().findtext("version") == groot_policy.__version__
    assert metadata.version("groot_policy") == groot_policy.__version__
