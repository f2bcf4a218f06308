# NF-ATC: the simulation service (REST API + operator console on 8000, 3D viewer on 8080).
#   docker build -t nfatc .
#   docker run --rm -p 8000:8000 -p 8080:8080 nfatc
#   docker run --rm -p 8000:8000 -p 8080:8080 nfatc nfatc serve --host 0.0.0.0 --scenario stream_crossing
# Bound to 0.0.0.0, changes need the operator token: -e NFATC_TOKEN=... or the one printed in the log.
# Runs are recorded in /data (a volume): -v nfatc-data:/data keeps them, and the last run resumes, across containers.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    NFATC_DATA_DIR=/data

WORKDIR /app
# The parts of the repository the service runs from (not a local .venv or .git).  web/ and
# scenarios/ are found relative to the packages, so the tree is installed in place (editable), as in
# the README.
COPY pyproject.toml README.md ./
COPY nav_core/ nav_core/
COPY server/ server/
COPY web/ web/
COPY scenarios/ scenarios/
RUN pip install -e .
# compile the numba kernels once at build time (nav_core/__pycache__), so a container starts warm
RUN python -c "from nav_core import compiled; compiled.warm_up()"

EXPOSE 8000 8080
VOLUME ["/data"]

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD python -c "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status == 200 else 1)"

CMD ["nfatc", "serve", "--host", "0.0.0.0"]
