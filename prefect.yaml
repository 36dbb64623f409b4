# The autolabel deployments. Register them on the Prefect server from the worker container:
#   docker compose exec prefect-worker prefect deploy --all
# POST /runs starts '<flow>/<AUTOLABEL_PREFECT_DEPLOYMENT>' (api/settings.py, default 'autolabel'):
# semim/autolabel, auto_label/autolabel and evaluate/autolabel below. auto_label_new/hourly labels,
# every hour, the sequences ingested since its last completed run (flows/auto_label_schedule.py).
# Every run reads AUTOLABEL_STORE_ROOT (the shared /data/store volume) and AUTOLABEL_TASK_RUNNER
# (threads, dask or ray) from the worker's environment (flows/settings.py).
# Locally no deployment and no server are needed: `autolabel semim ...` / `autolabel auto-label ...`
# run the same flows in-process on Prefect's temporary server.
name: autolabel
prefect-version: 3.9.4

build: null
push: null

# The worker image (Dockerfile) installs the project in /app.
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: /app

definitions:
  work_pool: &work_pool
    name: autolabel  # the pool the compose worker polls (AUTOLABEL_WORK_POOL)
    work_queue_name: default

deployments:
  - name: autolabel
    entrypoint: flows/semim.py:semim
    description: "SEMIM: pre-train on a labelled dataset, pseudo-label an unlabelled one, mixed-train a new model."
    tags: [autolabel, training]
    parameters:
      preset: cpu
    work_pool: *work_pool

  - name: autolabel
    entrypoint: flows/auto_label.py:auto_label
    description: Auto-label the sequences of a stored dataset with a registered model, optionally from keyframes.
    tags: [autolabel, labelling]
    work_pool: *work_pool

  - name: autolabel
    entrypoint: flows/evaluate.py:evaluate
    description: One Pass Evaluation of a model or of a run's stored tracks against the ground truth.
    tags: [autolabel, evaluation]
    work_pool: *work_pool

  - name: hourly
    entrypoint: flows/auto_label_schedule.py:auto_label_new
    description: Auto-label the sequences ingested since the last run, with the newest registered model.
    tags: [autolabel, labelling, scheduled]
    parameters: {}
    schedules:
      - cron: "0 * * * *"
        timezone: UTC
        active: true
    concurrency_limit: 1  # one scheduled run at a time: each labels what the previous ones did not
    work_pool: *work_pool
