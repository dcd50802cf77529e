# The merge of an auvpilot campaign (campaign-job.yaml): a second Job whose init container waits
# until the Indexed Job has finished, complete (every index succeeded) or failed (an index failed
# for good after its retries), or until WAIT_LIMIT_S has passed, whichever comes first; then
# `auvpilot campaign merge` joins the parts on the shared volume into summary.txt, summary.csv,
# runs.json and campaign.png beside them. If a shard is missing (failed, or not done in time),
# the merge fails and its log names the missing completion indices to rerun: a failed shard is
# reported at once, not after the limit.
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
  # A merge that names missing shards fails the same way when retried: no retries.
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: auvpilot-campaign-merge
    spec:
      restartPolicy: Never
      serviceAccountName: auvpilot-campaign-merge
      initContainers:
        # kubectl wait takes one condition, and a Job that failed never becomes Complete: poll
        # the Job's conditions instead (the kubectl image has bash). Exits 0 either way, so that
        # the merge runs and says what is missing.
        - name: wait-for-shards
          image: registry.k8s.io/kubectl:v1.31.0
          env:
            - name: CAMPAIGN_JOB
              value: auvpilot-campaign
            # The longest the campaign may take (here 12 h); past it, merge what is there.
            - name: WAIT_LIMIT_S
              value: "43200"
            - name: POLL_S
              value: "30"
          command: [/bin/bash, -c]
          args:
            - |
              waited=0
              while true; do
                conditions=$(kubectl get job "$CAMPAIGN_JOB" -o jsonpath='{range .status.conditions[?(@.status=="True")]}{.type}{" "}{end}')
                case " $conditions " in
                  *" Complete "*) echo "job/$CAMPAIGN_JOB complete: merging"; exit 0 ;;
                  *" Failed "*) echo "job/$CAMPAIGN_JOB failed: merging what finished"; exit 0 ;;
                esac
                if [ "$waited" -ge "$WAIT_LIMIT_S" ]; then
                  echo "job/$CAMPAIGN_JOB not finished after $WAIT_LIMIT_S s: merging what finished"
                  exit 0
                fi
                sleep "$POLL_S"
                waited=$((waited + POLL_S))
              done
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
