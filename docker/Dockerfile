# Spectator reward server on the CPU build of torch.
#   docker build -f docker/Dockerfile -t spectator .
#   docker run -p 8000:8000 spectator
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    SPECTATOR_HOST=0.0.0.0 \
    SPECTATOR_PORT=8000

WORKDIR /app
# The CPU wheel first: an unpinned torch would pull a multi-GB CUDA build.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
COPY pyproject.toml README.md ./
COPY spectator ./spectator
COPY models ./models
COPY service ./service
COPY tasks ./tasks
COPY training ./training
COPY client ./client
RUN pip install '.[service]' \
    && useradd --create-home --uid 10001 spectator \
    && mkdir -p /data && chown spectator /data

USER spectator
ENV SPECTATOR_LABEL_STORE=sqlite:////data/labels.db
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
    CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status != 200)"
CMD ["spectator", "serve"]
