# One image for every service of docker-compose.yml: the API, the Prefect server and the Prefect
# worker that runs the project's flows. Build: docker compose build (or docker build -t autolabel .).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# open3d needs libusb and libgomp at import time.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app

# torch first, alone, so the layer is cached and nothing below pulls another build of it.
# TORCH_INDEX_URL: a wheel index with CPU-only builds (the default index's wheels bundle CUDA).
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=
RUN if [ -n "$TORCH_INDEX_URL" ]; then \
        pip install "torch==${TORCH_VERSION}" --index-url "$TORCH_INDEX_URL"; \
    else \
        pip install "torch==${TORCH_VERSION}"; \
    fi

# Dependencies before the source, so editing code does not reinstall them.
COPY pyproject.toml README.md ./
RUN mkdir -p autolabel storage flows api \
    && touch autolabel/__init__.py storage/__init__.py flows/__init__.py api/__init__.py \
    && pip install . "uvicorn[standard]" \
    && pip uninstall -y autolabel

COPY autolabel ./autolabel
COPY storage ./storage
COPY flows ./flows
COPY api ./api
COPY cli ./cli
RUN pip install --no-deps .
# The deployments `prefect deploy --all` registers from the worker (their entry points: flows/).
COPY prefect.yaml ./

# Runs as an unprivileged user; the shared data volume is mounted at /data.
RUN useradd --create-home --uid 1000 autolabel && mkdir -p /data && chown autolabel /data
USER autolabel
ENV AUTOLABEL_STORE_ROOT=/data/store \
    AUTOLABEL_DATA_ROOTS=/data
VOLUME ["/data"]
EXPOSE 8000 4200

CMD ["autolabel", "serve", "--host", "0.0.0.0", "--port", "8000"]
