# The merge of an auvpilot campaign (campaign-job.yaml): a second Job whose init container waits
# until the Indexed Job is complete (every index succeeded), then `auvpilot campaign merge` joins
# the parts on the shared volume into summary.txt, summary.csv, runs.json and campaign.png beside
# them. If a shard is missing, the merge fails and its log names the missing completion indices.
# The waiting needs read access to Jobs: the ServiceAccount, Role and RoleBinding below.
#
#   kubectl apply -f deploy/k8s/campaign-job.yaml -f deploy/k8s/merge-job.yaml
#   kubectl logs -f job/auvpilot-campaign-merge
apiVersion: v1
kind: ServiceAccount
metadata:
  name: auvpilot-campaign-merge
---
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: auvpilot-campaign-merge
rules:
  - apiGroups: [batch]
    resources: [jobs]
    verbs: [get, list, watch]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: auvpilot-campaign-merge
subjects:
  - kind: ServiceAccount
    name: auvpilot-campaign-merge
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: auvpilot-campaign-merge
---
apiVersion: batch/v1
kind: Job
metadata:
  name: auvpilot-campaign-merge
  labels:
    app.kubernetes.io/name: auvpilot-campaign-merge
spec:
  completions: 1
  parallelism: 1
  backoffLimit: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: auvpilot-campaign-merge
    spec:
      restartPolicy: Never
      serviceAccountName: auvpilot-campaign-merge
      initContainers:
        # The image's entrypoint is kubectl.
        - name: wait-for-shards
          image: registry.k8s.io/kubectl:v1.31.0
          args:
            - wait
            - --for=condition=complete
            - --timeout=48h
            - job/auvpilot-campaign
      containers:
        - name: merge
          image: ghcr.io/example/auvpilot:0.1.0
          command:
            - auvpilot
            - campaign
            - merge
            - /results/robustness
            - --out
            - /results/robustness
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "1"
              memory: 1Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: auvpilot-campaign-results
