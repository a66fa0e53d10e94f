# sepengine: API + workers in one image. Multi-stage: build a wheel, install it into a slim runtime.
FROM python:3.11-slim AS build
WORKDIR /src
RUN pip install --no-cache-dir --upgrade pip build
COPY pyproject.toml README.md ./
COPY sepengine ./sepengine
COPY app ./app
RUN python -m build --wheel --outdir /dist

FROM python:3.11-slim AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    SEP_HOST=0.0.0.0 SEP_PORT=8000 SEP_DATABASE_URL=sqlite:////data/sepengine.db \
    NUMBA_CACHE_DIR=/tmp/numba-cache SEP_MIGRATIONS_DIR=/opt/sepengine/migrations
RUN useradd --create-home --uid 10001 sep && mkdir -p /data && chown sep /data
COPY --from=build /dist/*.whl /tmp/
RUN pip install --no-cache-dir "$(ls /tmp/*.whl)[service]" && rm /tmp/*.whl
# Compile the engine's kernels into the image (minutes on a small machine), so that a container
# starts in seconds; the cache belongs to the user the service runs as.
RUN sepengine warm-up --jobs 1 && chown -R sep "$NUMBA_CACHE_DIR"
COPY migrations /opt/sepengine/migrations
COPY alembic.ini /opt/sepengine/alembic.ini
WORKDIR /opt/sepengine
USER sep
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"
ENTRYPOINT ["sepengine"]
CMD ["serve"]
