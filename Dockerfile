# One image for every role (channel, agent, viz); the role is the container's command and
# the configuration comes from SWARM_* environment variables (docs/deploy.md).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY . /app
RUN pip install /app && (rerun analytics disable || true)

VOLUME ["/runs"]
EXPOSE 7447
ENTRYPOINT ["python", "/app/deploy/entrypoint.py"]
CMD ["agent"]
