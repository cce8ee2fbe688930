# One pass of `usip client` over the dataset, split in 4: pod k takes every 4th scan from k
# (JOB_COMPLETION_INDEX). Results already written are skipped, so a retried index resumes.
apiVersion: batch/v1
kind: Job
metadata:
  name: usip-detect
spec:
  completionMode: Indexed
  # Keep equal to USIP_SHARD_COUNT in configmap.yaml.
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 3
  maxFailedIndexes: 1
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: usip-detect
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: client
          image: usip:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["usip", "client"]
          args: ["--quiet", "--summary", "/tmp/summary.json"]
          envFrom:
            - configMapRef:
                name: usip-client
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: dataset
              mountPath: /data
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: dataset
          persistentVolumeClaim:
            claimName: usip-dataset
        - name: tmp
          emptyDir:
            sizeLimit: 16Mi
