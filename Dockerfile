# The project's own image: the orchestrator and the agents run from it (see docker-compose.yml).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY cpih_net ./cpih_net
COPY agents ./agents
COPY orchestrator ./orchestrator
COPY examples ./examples
RUN pip install --no-cache-dir . && useradd --create-home cpih
USER cpih
ENTRYPOINT ["cpih"]
