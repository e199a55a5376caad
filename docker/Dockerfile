# One image for the Dibble service and its workers.
#
#   docker build -f docker/Dockerfile -t dibble .                      # from the repository root
#   docker build -f docker/Dockerfile --build-arg EXTRAS=cluster -t dibble .   # with Dask
#
# Status: written against python:3.11-slim and `pip install .`, but never built or run:
# no Docker engine is available on the development machines. What was tried instead is the
# same commands (`dibble serve`, `dibble worker`) outside a container.
FROM python:3.11-slim

ARG EXTRAS=""
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    DIBBLE_DATA=/data

RUN useradd --create-home --uid 1000 dibble \
    && mkdir /data && chown dibble:dibble /data

WORKDIR /src
COPY pyproject.toml README.md* ./
COPY dem ./dem
COPY service ./service
COPY worker ./worker
RUN if [ -n "$EXTRAS" ]; then pip install ".[$EXTRAS]"; else pip install .; fi

USER dibble
WORKDIR /home/dibble
VOLUME /data
EXPOSE 8000

# /health is the one endpoint that needs no token.
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=4)"

# Binding 0.0.0.0 inside the container needs DIBBLE_TOKEN (the service refuses otherwise).
CMD ["dibble", "serve", "--host", "0.0.0.0", "--port", "8000", "--data", "/data"]
