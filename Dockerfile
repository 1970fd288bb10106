# Persona service image: API + embedded job workers, SUMO from PyPI, CPU-only torch.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PERSONA_HOST=0.0.0.0 \
    PERSONA_PORT=8000 \
    PERSONA_DATA_DIR=/data

# libsumo's wheel links against libGL and X11 (ldd shows them) even when no GUI is used.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libx11-6 libxext6 libxrender1 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --create-home --uid 1000 persona \
 && mkdir -p /data && chown persona:persona /data

WORKDIR /app
# CPU build of torch first: from PyPI an unpinned or Linux torch is the multi-GB CUDA build.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
COPY pyproject.toml README.md ./
COPY service ./service
COPY clients ./clients
COPY sumo_scenarios ./sumo_scenarios
RUN pip install ".[postgres,ray]"

USER persona
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/v1/health' % os.environ.get('PERSONA_PORT', '8000'), timeout=4)"]
ENTRYPOINT ["persona"]
CMD ["serve"]
