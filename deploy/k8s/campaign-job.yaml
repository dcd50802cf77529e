# An auvpilot campaign on Kubernetes: one Indexed Job whose pods each run one shard. Kubernetes
# gives each pod its 0-based JOB_COMPLETION_INDEX; AUVPILOT_SHARD_COUNT must equal `completions`
# (the pod is not told it). `auvpilot campaign` takes shard JOB_COMPLETION_INDEX + 1 of the count
# and its worker threads from the container's CPU limit (the cgroup quota), and writes
# /results/robustness/part-I-of-N.json atomically on the shared volume: a pod that is killed
# leaves no partial part, and its retry replaces it. merge-job.yaml joins the parts.
#
#   docker build -f deploy/k8s/Dockerfile -t REGISTRY/auvpilot:0.1.0 . && docker push ...
#   kubectl apply -f deploy/k8s/campaign-job.yaml -f deploy/k8s/merge-job.yaml
#
# The results volume must be ReadWriteMany (NFS, CephFS, a cloud file store) when the pods land
# on several nodes. Without storageClassName the claim asks the cluster's default class, which on
# most clusters is block storage (ReadWriteOnce only): the claim then stays Pending and no pod
# starts (`kubectl describe pvc auvpilot-campaign-results` says so). Set storageClassName to a
# class that provides ReadWriteMany (`kubectl get storageclass`: e.g. nfs-client, cephfs,
# azurefile, efs-sc, filestore), or bind the claim to a ReadWriteMany volume made by hand.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: auvpilot-campaign-results
spec:
  accessModes: [ReadWriteMany]
  # storageClassName: nfs-client
  resources:
    requests:
      storage: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: auvpilot-campaign
  labels:
    app.kubernetes.io/name: auvpilot-campaign
spec:
  completionMode: Indexed
  # Shards; keep AUVPILOT_SHARD_COUNT below equal to it.
  completions: 8
  # Pods at once; the rest queue.
  parallelism: 4
  # A failed shard is retried on its own, up to twice, without failing the others.
  backoffLimitPerIndex: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: auvpilot-campaign
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: ghcr.io/example/auvpilot:0.1.0
          command:
            - auvpilot
            - campaign
            - /opt/auvpilot/missions/campaign_robustness.toml
            - --out
            - /results/robustness
          env:
            - name: AUVPILOT_SHARD_COUNT
              value: "8"
          resources:
            # The CPU limit is the cgroup quota the campaign sizes its thread pool to.
            requests:
              cpu: "2"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: auvpilot-campaign-results
