# ssao-service on Mesa llvmpipe (CPU). Two render workers per pod, each with two llvmpipe threads, for the
# 2-CPU limit: one frame's serial parts overlap the other's (+25% renders/s against one worker, the same
# single-request latency: service/settings.py). Scale with pods (hpa.yaml), not with SSAO_WORKERS.
# os.cpu_count() in a container sees the node's cores, so the counts are set here explicitly.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ssao-service
  labels:
    app.kubernetes.io/name: ssao-service
    app.kubernetes.io/component: renderer
    ssao-service/variant: cpu
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: ssao-service
      ssao-service/variant: cpu
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ssao-service
        app.kubernetes.io/component: renderer
        ssao-service/variant: cpu
    spec:
      # uvicorn finishes in-flight requests for up to 30 s after SIGTERM; preStop waits for the endpoint
      # to leave the Service first.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: ssao
          image: ssao-service:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            - name: SSAO_HOST
              value: "0.0.0.0"
            - name: SSAO_PORT
              value: "8000"
            - name: SSAO_WORKERS
              value: "2"
            - name: SSAO_LP_NUM_THREADS
              value: "2"
            - name: SSAO_QUEUE_SIZE
              value: "8"
            - name: SSAO_REQUEST_TIMEOUT_S
              value: "60"
            - name: SSAO_MAX_UPLOAD_BYTES
              value: "67108864"
            - name: SSAO_MESH_CACHE_BYTES
              value: "536870912"
            - name: SSAO_LOG_JSON
              value: "true"
            # JSON list of keys, e.g. ["k1","k2"]; without the Secret no key is required.
            - name: SSAO_API_KEYS
              valueFrom:
                secretKeyRef:
                  name: ssao-api-keys
                  key: api-keys
                  optional: true
          resources:
            requests:
              cpu: "1"
              memory: 1536Mi  # the server ~260 MiB and two workers ~390 MiB each with a mesh in use
            limits:
              cpu: "2"
              memory: 4Gi
          # Imports and the first EGL context take a few seconds on a cold node.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 3
          # 503 until the render pool is up (and while it has no live worker).
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # The one writable folder: uploads spooled by the multipart parser, Mesa's shader cache
            # (MESA_SHADER_CACHE_DIR) and Numba's compiled kernels (NUMBA_CACHE_DIR).
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
