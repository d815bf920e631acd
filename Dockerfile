# The project's own image: the router, the orchestrator and the agents of docker-compose.yml
# all run from it. The `cpih` user's ids are fixed (1000:1000): the compose file's `bundles`
# service gives each bundle to that user (orchestrator/compose.py, BUNDLE_OWNER).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY cpih_net ./cpih_net
COPY agents ./agents
COPY orchestrator ./orchestrator
COPY examples ./examples
COPY deploy ./deploy
RUN pip install --no-cache-dir . \
    && groupadd --gid 1000 cpih && useradd --uid 1000 --gid 1000 --create-home cpih \
    && mkdir -p /bundle /results && chown cpih:cpih /results
USER cpih
ENTRYPOINT ["cpih"]
