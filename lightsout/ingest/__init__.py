"""Real flights: DJI photo and video-telemetry ingestion into the flight format, R-JPEG raw
thermal counts, footprint checks, and measurements of twin-trained models on real thermal frames.

Modules: ``metadata`` (JPEG segments, EXIF, DJI XMP), ``rjpeg`` (raw thermal block),
``ingest_flight`` (the ingestion step, ``main(conf, source_dir, out_dir)``), ``srt`` (DJI video
telemetry), ``footprint`` (ground footprint of a frame vs its altitude and laser range),
``real_thermal`` (vehicle-box coverage, class distribution and picture grids from class maps),
``deny_gnss`` (a GNSS-denied test flight from one with GNSS), ``site`` (a real site's three DJI
folders as the pipeline's ``ingest`` stage writes them, ``ingest_site(conf, out_dir)``).
"""

from .ingest_flight import IngestError, default_conf
from .ingest_flight import main as ingest
from .metadata import MetadataError, PhotoMetadata, read_photo_metadata
from .rjpeg import RawThermalError, UnknownConversionError, raw_to_celsius, read_thermal_raw

__all__ = [
    "IngestError",
    "MetadataError",
    "PhotoMetadata",
    "RawThermalError",
    "UnknownConversionError",
    "default_conf",
    "ingest",
    "raw_to_celsius",
    "read_photo_metadata",
    "read_thermal_raw",
]
