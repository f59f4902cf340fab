# The gspr service image: API (gspr serve) and Ray workers share it.
# Not built or run on the development machines (no Docker there): kept minimal on purpose.
FROM python:3.11-slim

RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md ./
COPY requirements ./requirements
COPY gspr ./gspr
COPY service ./service
COPY migrations ./migrations
# CPU torch via the constraints file; a GPU image would install its own torch first.
RUN pip install --no-cache-dir -c requirements/cpu-constraints.txt ".[service,postgres,ray]"

ENV GSPR_DATA_DIR=/data
VOLUME /data
EXPOSE 8000
CMD ["python", "-m", "gspr_service.cli", "serve", "--host", "0.0.0.0", "--port", "8000"]
