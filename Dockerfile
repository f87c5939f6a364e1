# One image for every terrain-fusion service: `docker compose` runs it once per service with a different command
# (see docker-compose.yml); the entrypoint is the `terrain` command line.
#
#   docker build -t terrain-fusion .
#   docker run --rm terrain-fusion service --help
FROM python:3.11-slim-bookworm

# libdc1394 (IEEE 1394 / USB stereo heads such as the Videre) for `terrain service capture` on the rover; the rest of
# the stack ships its native code in its wheels (opencv-python-headless needs no libGL/X11; zenoh, rerun, numpy,
# scikit-learn bundle theirs). Build with --build-arg WITH_DC1394=0 for a ground-station image without it.
ARG WITH_DC1394=1
RUN if [ "$WITH_DC1394" = "1" ]; then \
        apt-get update \
        && apt-get install -y --no-install-recommends libdc1394-25 \
        && rm -rf /var/lib/apt/lists/*; \
    fi

# one BLAS thread per service; glibc keeps freed frame buffers in the heap (services.runtime.supervisor.SERVICE_MALLOC)
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MALLOC_MMAP_THRESHOLD_=67108864 \
    MALLOC_TRIM_THRESHOLD_=268435456 \
    MALLOC_TOP_PAD_=67108864

WORKDIR /app
# the project from pyproject.toml; an editable install keeps REPO_ROOT at /app, where the services find the bundled
# models (recordings/beach.models) and their work folder (.terrain-work)
COPY pyproject.toml README.md ./
COPY pipeline/ pipeline/
COPY services/ services/
COPY schemas/ schemas/
COPY recordings/beach.models/ recordings/beach.models/
COPY recordings/beach.toml recordings/
RUN pip install -e . \
    && python -c "import zenoh, cv2, rerun, services.cli; services.cli.build_parser()"

# non-root; results are written to the /data/results volume, recordings read from /data/recordings
RUN useradd --create-home --uid 1000 --user-group terrain \
    && mkdir -p /app/.terrain-work /data/recordings /data/results \
    && chown terrain:terrain /app/.terrain-work /data/results
USER terrain
VOLUME ["/data/results"]
EXPOSE 7447

ENTRYPOINT ["terrain"]
CMD ["--help"]
